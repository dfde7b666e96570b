# The projected Gauss–Newton of pgn.yaml with its whole iteration as one torch.compile-d graph
# (the first evaluation is the same graph). The first solve of a shape compiles (cached in
# .torch_compile_cache/); needs a C++ compiler. Partial: objective and u_max at run time.
_target_: nnmpc.mpc.solvers.CompiledProjectedGaussNewton
_partial_: true
max_iter: 4
extra_iter: 4
extra_tol: 1.0e-3
tol: 1.0e-7
gtol: 1.0e-6
initial_damping: 1.0
damping_factors: [0.0, 0.1, 1.0, 10.0, 100.0]
curvature_floor: 1.0e-6
multi_start: 2
seed: 0
