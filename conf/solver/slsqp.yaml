# Baseline: scipy SLSQP on the same objective, exact autograd gradients, the input bounds as
# simple bounds (the paper used SQP). Partial: the caller passes the objective and u_max.
_target_: nnmpc.mpc.solvers.SLSQP
_partial_: true
max_iter: ${nnmpc.default:}
ftol: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
