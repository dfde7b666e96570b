# Trust-region saddle-free Newton on unconstrained z, u = u_max tanh(z) (a baseline of pnewton).
_target_: nnmpc.mpc.solvers.SquashedNewton
_partial_: true
max_iter: ${nnmpc.default:}
tol: ${nnmpc.default:}
gtol: ${nnmpc.default:}
max_step: ${nnmpc.default:} # initial trust radius (z units)
damping: ${nnmpc.default:}
fd_step: ${nnmpc.default:}
squash: ${nnmpc.default:} # tanh | sin
warm_limit: ${nnmpc.default:} # |u| / u_max cap of the starts
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
