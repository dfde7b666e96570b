# @package _global_
# The UR5 over its scene family (conf/scenario/ur5_family.yaml; README "Scene families"): every
# robot of the campaign its own rectangle, box, sphere (appearing mid-run) and plant mismatch,
# drawn from (seed, robot). The hybrid model with the Lyapunov law and the input disturbance
# estimate on (lyapunov_residual, input_posterior); the 3 cm clearance margin of ur5_path (conf/experiment/ur5_path.yaml
# says why). campaign.robots=128 for issue 20's bars.
defaults:
  - override /robot: ur5
  - override /scenario: ur5_family
  - override /model: hybrid
  - override /adaptation: lyapunov_residual   # docs/model.md#law-with-an-estimate
  - override /disturbance: input_posterior
campaign:
  robots: 16
cost:
  terms:
    clearance:
      d_safe: 0.03
