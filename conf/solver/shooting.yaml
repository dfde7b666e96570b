# Autograd shooting (SPEC §8). Partial: the caller passes the objective and v_max.
# optimizer: pnewton (projected trust-region Newton on u/V_max in [-1, 1], the default, picked by
# benchmarks/solver.py) | newton | bfgs | lbfgs | adam (on z with u = V_max squash(z)).
_target_: nnmpc.mpc.shooting.ShootingSolver
_partial_: true
optimizer: pnewton
max_iter: 8               # iteration cap (pnewton: one batched evaluation per iteration)
tol: 1.0e-7               # relative cost tolerance (Newton decrement / cost decrease)
gtol: 1.0e-6              # projected-gradient tolerance
lr: 0.3                   # adam / lbfgs step
initial_step: 0.5         # pnewton initial trust radius; bfgs first step (z units)
max_line_search: 8        # bfgs backtracking halvings
history_size: 10          # lbfgs memory
multi_start: 2            # starts solved as one batch: the warm start, 0 V, then random ones
squash: tanh              # tanh | sin (z-space optimizers)
warm_limit: 0.99          # |u|/V_max cap of z-space warm starts
seed: 0                   # random starts
damping: 1.0e-6           # Newton eigenvalue floor (relative)
max_step: 2.0             # trust radius cap / 4, and the z-space Newton radius
radius_factors: [0.25, 1.0, 4.0]   # pnewton: trust radii tried per iteration (one batched call)
gradient_candidate: false # pnewton: also try the long projected-gradient step
compile: false            # pnewton: one torch.compile-d graph per iteration (~5x faster solves;
                          # the first solve compiles, tens of seconds, cached in .torch_compile_cache)
