# @package _global_
# The UR5 on its path with a static box (conf/scenario/ur5_path.yaml).
# The prediction model is the hybrid (conf/model/hybrid.yaml: the nominal arm from its URDF plus
# residual MLPs adapted online), with the Lyapunov law and the input disturbance estimate on (the
# lyapunov_residual and input_posterior: README "Adaptation over a mismatch family"). On the
# nominal plant its prediction errors are 1e-5 rad (1 step) and 1e-4 rad
# (10 steps) against 0.005 / 0.06 rad for the learned joint MLPs (benchmarks/arm_models.py --hybrid);
# on a mismatched plant (+scenario.mismatch={payload:1.0,viscous_scale:1.5,armature_scale:1.2}) the
# law and the input estimate keep panda_path at 0.42 cm and ur5_path at 0.38 cm (hybrid with neither:
# 10.2 and 3.05 cm; the learned model without them 13.8 and 3.2 cm). README "The hybrid model".
# model=learned restores the joint MLPs; they ran with adaptation=none disturbance=none (with either
# on they destabilised the loop: panda_path 70-90 cm with the offset estimate; the law raised the
# 10-step error of panda_dynamic from 0.047 to 0.127 rad).
defaults:
  - override /robot: ur5
  - override /scenario: ur5_path
  - override /model: hybrid
  - override /adaptation: lyapunov_residual   # docs/model.md#law-with-an-estimate
  - override /disturbance: input_posterior
# A 3 cm clearance margin beyond the UR5's capsules (they already envelope its links): with the default
# 5 cm the forearm rests on that boundary for 1.5 s beside the box (a local minimum of the penalty at a
# 1 s horizon; more starts or N_P = 20 do not leave it): 4.5 cm tracking error, ur5_path RMSE 1.18 cm;
# with 3 cm 0.49 cm, 0 collisions, min clearance 3.0 cm.
cost:
  terms:
    clearance:
      d_safe: 0.03
