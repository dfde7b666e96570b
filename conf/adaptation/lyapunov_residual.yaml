# The Lyapunov law set for the hybrid model's residual (docs/model.md#law-with-an-estimate): its
# own a-priori error as e (a contraction whatever the disturbance estimate adds), and η small
# against the torque-driven arms' one-step errors (1e-5-1e-3 rad at T = 0.1 s), so that each
# update removes the fraction 1 - λ = 10 % of the error instead of refitting every sample.
# Chosen on 8 Panda robots of the mismatch family, seed 201 (README "Adaptation over a mismatch family").
defaults:
  - lyapunov
  - _self_
eta: 1.0e-6
error: own
