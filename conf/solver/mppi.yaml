# Sampling peer of pgn: MPPI (model predictive path integral) on u / u_max in [-1, 1], the same
# learned model and cost; K samples x B problems in one batched objective call per iteration
# (nnmpc/mpc/solvers/mppi.py). engine=pytorch_mppi needs the extra: pip install 'nnmpc[mppi]'.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.MPPI
_partial_: true
engine: ${nnmpc.default:} # torch (the update written here) | pytorch_mppi (the package's; the mppi extra)
# Tuned on the S1 closed loop, its first 40 s (benchmarks/solver.py --mppi-tune-loop paper4dof: lowest RMSE
# without collisions; the reported loops are S2 and panda_dynamic), with (samples, iterations) pairs
# that take about pgn's solve time. Tuned on static S2 problems alone (--mppi-tune) the steps come
# out small (noise 0.05), which refines a good warm start but cannot follow S2 (42 cm RMSE).
# noise is a fraction of u_max: on the Panda (torques on top of gravity compensation, a few % of its
# efforts) use solver.noise=0.01 solver.temperature=0.03 (tuned on panda_path: --mppi-tune-loop panda).
samples: ${nnmpc.default:} # K perturbed plans per problem and iteration
iterations: ${nnmpc.default:} # MPPI updates per solve
temperature: ${nnmpc.default:} # lambda, cost units
noise: ${nnmpc.default:}  # sigma of the perturbations, u / u_max units
noise_decay: ${nnmpc.default:} # factor on sigma after each iteration
multi_start: ${nnmpc.default:}
seed: ${nnmpc.default:}   # the noise (the same draws at every solve and for every problem)
