# @package _global_
# The Franka Panda catching a moving target (conf/scenario/panda_target.yaml).
# No disturbance estimate: on these torque-driven arms the offset estimate (input or residual, at
# any noise_scale) drives the loop unstable within seconds of the first motion (panda_path: 70-90 cm
# RMSE, 35-54 collisions), filter=0.9 gives 0.90 cm, none 0.52 cm. The scenarios have no load change.
defaults:
  - override /robot: panda
  - override /scenario: panda_target
  - override /disturbance: none
