# Baseline: scipy SLSQP on the same objective, exact autograd gradients, voltage bounds
# (the paper used SQP). Partial: the caller passes the objective and v_max.
_target_: nnmpc.mpc.slsqp.SLSQPSolver
_partial_: true
max_iter: 100
ftol: 1.0e-6
