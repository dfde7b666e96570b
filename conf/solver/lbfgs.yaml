# torch.optim.LBFGS (strong Wolfe) on z, u = u_max tanh(z), on the summed cost (a baseline).
_target_: nnmpc.mpc.solvers.LBFGS
_partial_: true
max_iter: ${nnmpc.default:}
tol: ${nnmpc.default:}    # tolerance_change
gtol: ${nnmpc.default:}   # tolerance_grad
lr: ${nnmpc.default:}
history_size: ${nnmpc.default:}
squash: ${nnmpc.default:}
warm_limit: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
