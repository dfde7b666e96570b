# Franka Panda, reach (docs/model.md#arms): one static point in front of the robot, no obstacles, 10 s.
# Coordinates in the robot's base frame (panda_link0), z up, m; the start is the ready posture.
_target_: nnmpc.scenarios.Scenario
name: panda_reach
duration: 10.0
reference: {kind: point, point: [0.45, 0.2, 0.45]}
boxes: {}
spheres: {}
theta0: ${robot.theta0}
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
