# Franka Panda, moving target (docs/model.md#arms): the end effector must catch a target circling at
# 0.05 m/s (radius 0.10 m, 0.5 rad/s) in the plane x = 0.45 m in front of the robot; caught when
# within 3 cm for 2 s in a row. 30 s; the bar is a capture within half of it.
_target_: nnmpc.scenarios.Scenario
name: panda_target
duration: 30.0
reference:
  kind: target
  motion: {kind: circle, center: [0.45, 0.0, 0.45], radius: 0.10, axis: [1.0, 0.0, 0.0], angular_speed: 0.5}
boxes: {}
spheres: {}
theta0: ${robot.theta0}
capture_radius: ${nnmpc.default:}
capture_hold: 2.0
mass_change: ${nnmpc.default:}
mass_delta: ${nnmpc.default:}
faults: {}
seed: ${seed}
