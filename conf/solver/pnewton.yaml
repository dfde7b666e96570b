# Projected trust-region Newton on u / u_max in [-1, 1] (the default until pgn, docs/model.md#nmpc):
# exact autograd gradients, forward-difference Hessian, K trust radii per batched evaluation.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.ProjectedNewton
_partial_: true
max_iter: 8               # iteration cap (one batched evaluation per iteration)
tol: 1.0e-7               # relative Newton-decrement tolerance
gtol: 1.0e-6              # free-gradient tolerance
initial_step: 0.5         # initial trust radius (u / u_max units)
max_step: 2.0             # the trust radius is capped at 4 max_step
damping: 1.0e-6           # eigenvalue floor of the saddle-free model (relative)
fd_step: null             # forward-difference step (null: 1e-6 in float64)
radius_factors: [0.25, 1.0, 4.0]   # trust radii tried per iteration (one batched call)
gradient_candidate: false # also try the long projected-gradient step
multi_start: 2            # starts solved as one batch: the warm start, zero input, then random ones
seed: 0                   # random starts
