# Batched dense BFGS with Armijo backtracking on z, u = u_max tanh(z) (a baseline).
_target_: nnmpc.mpc.solvers.BFGS
_partial_: true
max_iter: ${nnmpc.default:}
tol: ${nnmpc.default:}    # relative cost-decrease tolerance
gtol: ${nnmpc.default:}
initial_step: ${nnmpc.default:} # first step length (z units)
max_line_search: ${nnmpc.default:} # backtracking halvings
squash: ${nnmpc.default:}
warm_limit: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
