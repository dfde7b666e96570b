# Batched dense BFGS with Armijo backtracking on z, u = u_max tanh(z) (a baseline).
_target_: nnmpc.mpc.solvers.BFGS
_partial_: true
max_iter: 8
tol: 1.0e-7               # relative cost-decrease tolerance
gtol: 1.0e-6
initial_step: 0.5         # first step length (z units)
max_line_search: 8        # backtracking halvings
squash: tanh
warm_limit: 0.99
multi_start: 2
seed: 0
