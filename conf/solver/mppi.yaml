# Sampling peer of pgn: MPPI (model predictive path integral) on u / u_max in [-1, 1], the same
# learned model and cost; K samples x B problems in one batched objective call per iteration
# (nnmpc/mpc/solvers/mppi.py). engine=pytorch_mppi needs the extra: pip install 'nnmpc[mppi]'.
# Partial: the caller passes the objective and the robot's u_max.
_target_: nnmpc.mpc.solvers.MPPI
_partial_: true
engine: torch             # torch (the update written here) | pytorch_mppi (the PyPI package's MPPI_Batched; the mppi extra)
samples: 256              # K perturbed plans per problem and iteration
iterations: 4             # MPPI updates per solve
temperature: 1.0e-3       # lambda, cost units
noise: 0.1                # sigma of the perturbations, u / u_max units
noise_decay: 1.0          # factor on sigma after each iteration
multi_start: 1
seed: 0                   # the noise (the same draws at every solve and for every problem)
