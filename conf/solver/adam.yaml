# torch.optim.Adam on z, u = u_max tanh(z) (a baseline).
_target_: nnmpc.mpc.solvers.Adam
_partial_: true
max_iter: ${nnmpc.default:}
gtol: ${nnmpc.default:}
lr: ${nnmpc.default:}     # z units
squash: ${nnmpc.default:}
warm_limit: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
