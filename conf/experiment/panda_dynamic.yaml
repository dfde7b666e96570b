# @package _global_
# The Franka Panda on its path with the static box and a moving sphere (conf/scenario/panda_dynamic.yaml).
# The prediction model is the hybrid (conf/model/hybrid.yaml: the nominal arm from its URDF plus
# residual MLPs adapted online), with the Lyapunov law and the input disturbance estimate on (the
# global defaults). On the nominal plant its prediction errors are 1e-5 rad (1 step) and 1e-4 rad
# (10 steps) against 0.005 / 0.06 rad for the learned joint MLPs (benchmarks/arm_models.py --hybrid);
# with a 1 kg payload picked up at 8 s on panda_path the law and the input estimate keep the RMSE at
# 0.46 cm (hybrid with neither: 9.4 cm; the law alone 0.71 cm; the learned model 5.3 cm).
# model=learned restores the joint MLPs; they ran with adaptation=none disturbance=none (with either
# on they destabilised the loop: panda_path 70-90 cm with the offset estimate; the law raised the
# 10-step error of panda_dynamic from 0.047 to 0.127 rad).
defaults:
  - override /robot: panda
  - override /scenario: panda_dynamic
  - override /model: hybrid
