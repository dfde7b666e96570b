# @package _global_
# The Franka Panda catching a moving target (conf/scenario/panda_target.yaml).
# No disturbance estimate: on these torque-driven arms the offset estimate (input or residual, at
# any noise_scale) drives the loop unstable within seconds of the first motion (panda_path: 70-90 cm
# RMSE, 35-54 collisions), filter=0.9 gives 0.90 cm, none 0.52 cm. The scenarios have no load change.
# No online adaptation either: the Lyapunov law (λ = 0.9) raises the torque-driven models' prediction
# errors (panda_dynamic 1-step 0.0055 -> 0.0088 rad, 10-step 0.047 -> 0.127 rad) and the tracking RMSE
# (panda_path 0.40 -> 0.52 cm, panda_dynamic 0.28 -> 1.16, ur5_dynamic 0.46 -> 0.60; ur5_path 0.52 / 0.49).
defaults:
  - override /robot: panda
  - override /scenario: panda_target
  - override /disturbance: none
  - override /adaptation: none
