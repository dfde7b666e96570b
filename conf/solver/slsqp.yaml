# Baseline: scipy SLSQP on the same objective, exact autograd gradients, the input bounds as
# simple bounds (the paper used SQP). Partial: the caller passes the objective and u_max.
_target_: nnmpc.mpc.solvers.SLSQP
_partial_: true
max_iter: 100
ftol: 1.0e-6
multi_start: 1
