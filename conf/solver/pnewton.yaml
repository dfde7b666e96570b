# Projected trust-region Newton on u / u_max in [-1, 1] (the default until pgn, docs/model.md#nmpc):
# exact autograd gradients, forward-difference Hessian, K trust radii per batched evaluation.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.ProjectedNewton
_partial_: true
max_iter: ${nnmpc.default:} # iteration cap (one batched evaluation per iteration)
tol: ${nnmpc.default:}    # relative Newton-decrement tolerance
gtol: ${nnmpc.default:}   # free-gradient tolerance
initial_step: ${nnmpc.default:} # initial trust radius (u / u_max units)
max_step: ${nnmpc.default:} # the trust radius is capped at 4 max_step
damping: ${nnmpc.default:} # eigenvalue floor of the saddle-free model (relative)
fd_step: ${nnmpc.default:} # forward-difference step (null: 1e-6 in float64)
radius_factors: ${nnmpc.default:}  # trust radii tried per iteration (one batched call)
gradient_candidate: ${nnmpc.default:} # also try the long projected-gradient step
multi_start: ${nnmpc.default:} # starts solved as one batch: the warm start, zero input, then random ones
seed: ${nnmpc.default:}   # random starts
