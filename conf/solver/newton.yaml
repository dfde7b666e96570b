# Trust-region saddle-free Newton on unconstrained z, u = u_max tanh(z) (a baseline of pnewton).
_target_: nnmpc.mpc.solvers.SquashedNewton
_partial_: true
max_iter: 8
tol: 1.0e-7
gtol: 1.0e-6
max_step: 2.0             # initial trust radius (z units)
damping: 1.0e-6
fd_step: null
squash: tanh              # tanh | sin
warm_limit: 0.99          # |u| / u_max cap of the starts
multi_start: 2
seed: 0
