# nnmpc root config. Compose experiments with group choices and experiment=<name>.
defaults:
  - robot: paper4dof
  - scenario: rectangle_dynamic
  - model: learned
  - adaptation: lyapunov
  - object_predictor: nn
  - solver: pgn
  - disturbance: input
  - cost: paper
  - logger: rerun
  - campaign: single
  - profile: steps
  - _self_
  - experiment: null

job: closed_loop        # closed_loop: the NMPC against the scenario; open_loop: drive the plant with `profile`
seed: 0
torch_threads: 1        # small-tensor code is much slower with 2 threads under any other load
sample_time: ${robot.sample_time}   # T, s: the robot's (paper4dof: 0.5 s, docs/model.md#sampling)
duration: 20.0          # s, open_loop only (a scenario sets its own duration)
mpc:
  horizon: ${robot.horizon}                  # N_P: the robot's (paper4dof: 5)
  control_horizon: ${robot.control_horizon}  # N_C, 1 <= N_C <= N_P (paper4dof: 2)
controller:
  max_error: 1.0          # rad: an identification error above this (or non-finite) is not learned from
  measurement_gate: 2.0   # rad: a measured angle that jumped more than this in one sample is treated as missing
  max_rejections: 2       # ... at most this many samples in a row
plant:
  substeps: 10          # RK4 steps per sample period
  compile: false        # torch.compile the plant's RK4 step (torch backend; pays off for long runs)
  backend: auto         # auto | torch | pinocchio: rigid-body backend of the simulated robot
  joint_stops: true     # hard, inelastic stops at the joint limits (revolute joints): a real arm does not spin through them
  theta0: ${robot.theta0}   # rad, at rest; job=open_loop only (closed loops use scenario.theta0)
run_dir: null           # null: outputs/DATE/HH-MM-SS-ffffff_PID (unique per run); a path: this run's directory (Hydra's files too)
overwrite: false        # true: replace another run's files in run_dir (refused otherwise)
debug: false            # true: user errors (bad config, checkpoint, path) show their traceback
progress: true          # progress bar on stderr while the loop runs
snapshot_every: 50      # samples: timeseries.npz and a partial metrics.json are refreshed this often ...
snapshot_seconds: 10.0  # ... or after this much wall time (a SIGKILL loses at most that much)

hydra:
  job:
    chdir: false
  run:
    dir: ${nnmpc.run_dir:${run_dir},outputs/${nnmpc.now:%Y-%m-%d}/${nnmpc.now:%H-%M-%S-%f}_${nnmpc.pid:}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  help:
    app_name: nnmpc-run
