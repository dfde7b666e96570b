# @package _global_
# The Franka Panda over its scene family (conf/scenario/panda_family.yaml; README "Scene families"):
# every robot of the campaign its own rectangle, box, sphere (appearing mid-run) and plant mismatch,
# drawn from (seed, robot). The hybrid model with the Lyapunov law and the input disturbance
# estimate on (lyapunov_residual, input_posterior). campaign.robots=128 for issue 20's bars.
defaults:
  - override /robot: panda
  - override /scenario: panda_family
  - override /model: hybrid
  - override /adaptation: lyapunov_residual   # docs/model.md#law-with-an-estimate
  - override /disturbance: input_posterior
campaign:
  robots: 16
