# torch.optim.Adam on z, u = u_max tanh(z) (a baseline).
_target_: nnmpc.mpc.solvers.Adam
_partial_: true
max_iter: 8
gtol: 1.0e-6
lr: 0.3                   # z units
squash: tanh
warm_limit: 0.99
multi_start: 2
seed: 0
