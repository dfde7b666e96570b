# torch.optim.LBFGS (strong Wolfe) on z, u = u_max tanh(z), on the summed cost (a baseline).
_target_: nnmpc.mpc.solvers.LBFGS
_partial_: true
max_iter: 8
tol: 1.0e-7               # tolerance_change
gtol: 1.0e-6              # tolerance_grad
lr: 0.3
history_size: 10
squash: tanh
warm_limit: 0.99
multi_start: 2
seed: 0
