# The projected Newton of pnewton.yaml with one torch.compile-d graph per iteration (candidates
# without gradient, Hessian only at the accepted point). The first solve of a shape compiles
# (cached in .torch_compile_cache/); needs a C++ compiler. Partial: objective and u_max at run time.
_target_: nnmpc.mpc.solvers.CompiledProjectedNewton
_partial_: true
max_iter: 8
tol: 1.0e-7
gtol: 1.0e-6
initial_step: 0.5
max_step: 2.0
damping: 1.0e-6
fd_step: null
radius_factors: [0.25, 1.0, 4.0]
gradient_candidate: false
multi_start: 2
seed: 0
