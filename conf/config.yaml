# nnmpc root config. Compose experiments with group choices and experiment=<name>.
defaults:
  - robot: paper4dof
  - profile: steps
  - logger: rerun
  - _self_

job: open_loop          # open_loop: drive the plant with `profile` (no controller)
seed: 0
torch_threads: 1        # small-tensor code is much slower with 2 threads under any other load
sample_time: 0.5        # T, s (SPEC §4)
duration: 20.0          # s
plant:
  substeps: 10          # RK4 steps per sample period
  theta0: [0.0, 0.6, -1.2, 0.6]   # rad, at rest
run_dir: null           # null: Hydra's run directory (outputs/DATE/TIME), or the cwd outside Hydra

hydra:
  job:
    chdir: false
