# Projected Gauss–Newton on u / u_max in [-1, 1] (the default NMPC solver, docs/model.md#nmpc): exact
# forward-mode gradients and a Gauss–Newton curvature from one evaluation, K Levenberg–Marquardt
# candidates per batched call, the accepted point's evaluation reused for the result.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.ProjectedGaussNewton
_partial_: true
max_iter: ${nnmpc.default:} # iteration cap (real-time iterations from the shifted previous plan)
extra_iter: ${nnmpc.default:} # quality check: up to this many more for rows still far from converged ...
extra_tol: ${nnmpc.default:} # ... whose Newton decrement is above extra_tol (1 + |J|) after max_iter
tol: ${nnmpc.default:}    # relative Newton-decrement tolerance
gtol: ${nnmpc.default:}   # free-gradient tolerance
initial_damping: ${nnmpc.default:} # μ of the first iteration, relative to the largest curvature
damping_factors: ${nnmpc.default:}              # μ·factor tried per iteration (one batched call)
curvature_floor: ${nnmpc.default:} # eigenvalue floor of the model (relative)
multi_start: ${nnmpc.default:} # starts solved as one batch: the warm start, zero input, then random ones
seed: ${nnmpc.default:}   # random starts
