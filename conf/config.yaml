# nnmpc root config. Compose experiments with group choices and experiment=<name>.
defaults:
  - robot: paper4dof
  - scenario: rectangle_dynamic
  - model: learned
  - adaptation: lyapunov
  - object_predictor: nn
  - solver: pgn
  - disturbance: input
  - guard: none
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
  backend: auto         # auto | torch | pinocchio | mujoco: rigid-body backend of the simulated robot
  joint_stops: true     # hard, inelastic stops at the joint limits (revolute joints): a real arm does not spin through them
  theta0: ${robot.theta0}   # rad, at rest; job=open_loop only (closed loops use scenario.theta0)
  mujoco:               # plant.backend=mujoco only (README "MuJoCo plant"); any number may be drawn per robot
    mjcf: null          # the user's MJCF instead of the arm built from the robot's URDF
    joint_names: null   # its hinge joints in the robot's joint order (null: the robot's joint names)
    timestep: 0.002     # s, the largest MuJoCo step (the step used divides T / plant.substeps)
    integrator: implicitfast  # implicitfast | implicit | rk4 | euler
    contacts: true      # MuJoCo's contacts (arm-obstacle and arm self-contacts)
    limits: true        # the URDF joint limits as MuJoCo joint limits (MuJoCo's plant.joint_stops)
    collision: urdf     # urdf: the URDF's collision shapes (the robot's capsules where a link has none) | capsules
    threads: null       # mujoco.rollout threads (null: min(B, CPUs))
    payload: {mass: 0.0, offset: [0.0, 0.0, 0.0]}  # kg at offset m in the end-effector frame (mismatch)
    armature: 0.0       # kg m^2 per joint, added to the robot's (mismatch; a scalar, a list or {joint: value})
    damping: 0.0        # N m s/rad per joint, added (mismatch)
    frictionloss: 0.0   # N m per joint, added to MuJoCo's dry friction (mismatch)
    link_mass_scale: 1.0  # per link (or {link: factor}), inertias scale with it (mismatch)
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
