# nnmpc root config. Compose experiments with group choices and experiment=<name>.
defaults:
  - robot: paper4dof
  - scenario: rectangle_dynamic
  - model: learned
  - adaptation: lyapunov
  - object_predictor: nn
  - solver: pgn
  - cost: paper
  - logger: rerun
  - profile: steps
  - _self_
  - experiment: null

job: closed_loop        # closed_loop: the NMPC against the scenario; open_loop: drive the plant with `profile`
seed: 0
torch_threads: 1        # small-tensor code is much slower with 2 threads under any other load
sample_time: 0.5        # T, s (SPEC §4)
duration: 20.0          # s, open_loop only (a scenario sets its own duration)
mpc:
  horizon: 5            # N_P
  control_horizon: 2    # N_C, 1 <= N_C <= N_P
controller:
  disturbance: input          # offset-free MPC estimate: input (voltage offset) | residual (output offset) | none (the paper)
  disturbance_weights: prior  # estimate with the weights in force before adapting (prior) or the adapted ones (posterior)
  disturbance_filter: 0.0     # beta in [0, 1): d(k) = beta d(k-1) + (1 - beta) estimate(k)
  disturbance_noise_scale: 1.5  # q > 0 (V for input; target units for residual): noise-adaptive gain K = q^2/(q^2 + s^2), s a robust noise level; null: off (the raw estimate)
  disturbance_window: 16      # W >= 3 raw estimates the noise level s is taken over
plant:
  substeps: 10          # RK4 steps per sample period
  compile: false        # torch.compile the plant's RK4 step (pays off for long runs)
  theta0: [0.0, 0.6, -1.2, 0.6]   # rad, at rest; job=open_loop only (closed loops use scenario.theta0)
run_dir: null           # null: Hydra's run directory (outputs/DATE/TIME), or the cwd outside Hydra
progress: true          # progress bar on stderr while the loop runs

hydra:
  job:
    chdir: false
