# UR5, reach (docs/model.md#arms): one static point in front of the robot, no obstacles, 10 s. Base frame
# (base_link), z up, m; the start is the home posture (end effector at (0.49, 0.11, 0.43)).
_target_: nnmpc.scenarios.Scenario
name: ur5_reach
duration: 10.0
reference: {kind: point, point: [0.40, 0.30, 0.50]}
boxes: {}
spheres: {}
theta0: ${robot.theta0}
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
