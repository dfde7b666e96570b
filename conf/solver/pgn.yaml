# Projected Gauss–Newton on u / u_max in [-1, 1] (the default NMPC solver, docs/model.md#nmpc): exact
# forward-mode gradients and a Gauss–Newton curvature from one evaluation, K Levenberg–Marquardt
# candidates per batched call, the accepted point's evaluation reused for the result.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.ProjectedGaussNewton
_partial_: true
max_iter: 4               # iteration cap (real-time iterations from the shifted previous plan)
extra_iter: 4             # quality check: up to this many more for rows still far from converged ...
extra_tol: 1.0e-3         # ... whose Newton decrement is above extra_tol (1 + |J|) after max_iter
tol: 1.0e-7               # relative Newton-decrement tolerance
gtol: 1.0e-6              # free-gradient tolerance
initial_damping: 1.0       # μ of the first iteration, relative to the largest curvature
damping_factors: [0.0, 0.1, 1.0, 10.0, 100.0]   # μ·factor tried per iteration (one batched call)
curvature_floor: 1.0e-6   # eigenvalue floor of the model (relative)
multi_start: 2            # starts solved as one batch: the warm start, zero input, then random ones
seed: 0                   # random starts
