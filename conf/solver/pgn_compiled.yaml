# The projected Gauss–Newton of pgn.yaml with its whole iteration as one torch.compile-d graph
# (the first evaluation is the same graph). The first solve of a shape compiles (cached in
# .torch_compile_cache/); needs a C++ compiler. Partial: objective and u_max at run time.
_target_: nnmpc.mpc.solvers.CompiledProjectedGaussNewton
_partial_: true
max_iter: ${nnmpc.default:}
extra_iter: ${nnmpc.default:}
extra_tol: ${nnmpc.default:}
tol: ${nnmpc.default:}
gtol: ${nnmpc.default:}
initial_damping: ${nnmpc.default:}
damping_factors: ${nnmpc.default:}
curvature_floor: ${nnmpc.default:}
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}
