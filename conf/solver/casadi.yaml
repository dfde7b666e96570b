# Baseline: the same NMPC problem as CasADi SX expressions (learned joint MLPs, kinematics,
# distances, cost [4] + penalties), exact AD derivatives, solved by IPOPT or CasADi's sqpmethod.
# Needs the optional extra: pip install -e '.[bench]'. Partial: the caller passes the objective
# and the robot's u_max. Real-time settings: warm start (shifted plan and IPOPT bound multipliers),
# print_level 0, print_time off, capped iterations.
_target_: nnmpc.mpc.solvers.CasadiSolver
_partial_: true
method: ${nnmpc.default:}   # ipopt | sqpmethod
qpsol: ${nnmpc.default:}    # sqpmethod's QP solver: qpoases | osqp
max_iter: ${nnmpc.default:} # ipopt.max_iter / sqpmethod max_iter
tol: ${nnmpc.default:}      # ipopt.tol (scaled NLP error); sqpmethod tol_du and tol_pr
acceptable_tol: ${nnmpc.default:} # ipopt.acceptable_tol ...
acceptable_iter: ${nnmpc.default:} # ... met for this many iterations in a row ends the solve early
multi_start: ${nnmpc.default:} # 1: the warm start; 2: also zero input, keep the better (as solver=pnewton)
warm_start_multipliers: ${nnmpc.default:} # ipopt: bound multipliers of the last solve, shifted with the plan
mu_init: ${nnmpc.default:}  # ipopt initial barrier parameter (small: the warm start is near-optimal)
convexify: ${nnmpc.default:} # sqpmethod: convexify_strategy of the exact Hessian (eigen-clip | eigen-reflect | regularize)
max_line_search: ${nnmpc.default:} # sqpmethod: max_iter_ls (its default 3 stalls on this problem)
options: {}                 # extra nlpsol options, e.g. {ipopt.linear_solver: mumps}
