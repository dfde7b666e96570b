# The projected Newton of pnewton.yaml with one torch.compile-d graph per iteration (candidates
# without gradient, Hessian only at the accepted point). The first solve of a shape compiles
# (cached in .torch_compile_cache/); needs a C++ compiler. Partial: objective and u_max at run time.
_target_: nnmpc.mpc.solvers.CompiledProjectedNewton
_partial_: true
max_iter: ${nnmpc.default:}
tol: ${nnmpc.default:}
gtol: ${nnmpc.default:}
initial_step: ${nnmpc.default:}
max_step: ${nnmpc.default:}
damping: ${nnmpc.default:}
fd_step: ${nnmpc.default:}
radius_factors: ${nnmpc.default:}
gradient_candidate: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
