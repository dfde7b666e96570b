# @package _global_
# The UR5 on its path with a static box (conf/scenario/ur5_path.yaml).
# No disturbance estimate: on these torque-driven arms the offset estimate (input or residual, at
# any noise_scale) drives the loop unstable within seconds of the first motion (panda_path: 70-90 cm
# RMSE, 35-54 collisions), filter=0.9 gives 0.90 cm, none 0.52 cm. The scenarios have no load change.
# No online adaptation either: the Lyapunov law (λ = 0.9) raises the torque-driven models' prediction
# errors (panda_dynamic 1-step 0.0055 -> 0.0088 rad, 10-step 0.047 -> 0.127 rad) and the tracking RMSE
# (panda_path 0.40 -> 0.52 cm, panda_dynamic 0.28 -> 1.16, ur5_dynamic 0.46 -> 0.60; ur5_path 0.52 / 0.49).
defaults:
  - override /robot: ur5
  - override /scenario: ur5_path
  - override /disturbance: none
  - override /adaptation: none
# A 3 cm clearance margin beyond the UR5's capsules (they already envelope its links): with the default
# 5 cm the forearm rests on that boundary for 1.5 s beside the box (a local minimum of the penalty at a
# 1 s horizon; more starts or N_P = 20 do not leave it): 4.5 cm tracking error, ur5_path RMSE 1.18 cm;
# with 3 cm 0.49 cm, 0 collisions, min clearance 3.0 cm.
cost:
  terms:
    clearance:
      d_safe: 0.03
