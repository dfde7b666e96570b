# Offline pretraining of the joint predictor (docs/model.md#pretraining): `python -m train.pretrain` (nnmpc-pretrain).
# Any robot config works (`robot=panda`, or your own conf/robot/<name>.yaml); the sample time and
# the horizon come from it. Regenerate the packaged checkpoints with
#   python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt
#   python -m train.pretrain model.inputs=paper \
#       output.checkpoint=nnmpc/predictors/checkpoints/paper4dof_paper_inputs.pt
#   python -m train.pretrain robot=panda output.checkpoint=nnmpc/predictors/checkpoints/panda.pt
#   python -m train.pretrain robot=ur5 output.checkpoint=nnmpc/predictors/checkpoints/ur5.pt
defaults:
  - robot: paper4dof
  - _self_

seed: 0
torch_threads: 1
sample_time: ${robot.sample_time}   # T, s: the robot's (paper4dof 0.5 s); the checkpoint is only valid for this T
plant:
  substeps: 10            # RK4 steps per sample period

model:
  hidden: 10              # tanh units per joint net (paper: 10)
  target: increment       # increment: θ(k+1) − θ(k); angle: θ(k+1) (the paper's eq. [15])
  # paper: (θ, Δθ, u_i(k)), 2n+1 inputs; paper+prev_voltage: + u_i(k−1); all: (θ, Δθ, u(k)), 3n;
  # all+prev: + u(k−1), 4n; auto: paper+prev_voltage for DC-motor arms, all+prev for torque-driven
  # ones (joints coupled through M^-1; measured with benchmarks/predictors.py --robots panda ur5)
  inputs: auto
  dtype: float64

data:                     # excitation of the nominal plant (train.data.collect_trajectories)
  n_train: 480            # trajectories used for fitting
  n_val: 120              # held-out trajectories (validation metrics), same mix of kinds
  steps: 100              # samples per trajectory
  # auto: open_loop for DC-motor arms (the patterns are the voltages, docs/model.md#pretraining), feedback for
  # torque-driven arms (the patterns add to a computed-torque PD's torque; see `feedback`)
  excitation: auto
  # Share of the trajectories per input pattern. Measured (see benchmarks/predictors.py and
  # the issue-3 note): with V_i(k−1) among the inputs, mixing in the per-sample patterns did not
  # lower the 5-step error on held-out per-sample data and raised it (joint 3: ~0.045 → ~0.065
  # rad) on closed-loop NMPC states under random plans, so the default is piecewise only.
  kinds:
    piecewise: 1.0        # random piecewise-constant levels (docs/model.md#pretraining)
    per_sample: 0.0       # a new random voltage every sample (as an NMPC re-plans)
    random_walk: 0.0      # smooth random walks
    bang_bang: 0.0        # ±amplitude with random sign switches
    dither: 0.0           # piecewise levels plus per-sample dither
  hold: [2, 12]           # hold time of each piecewise level, samples (per joint)
  amplitude: [0.03, 1.0]  # open-loop input amplitude range, fraction of u_max (log-uniform per traj/joint)
  walk_step: [0.05, 0.5]  # random-walk step std, fraction of the amplitude (log-uniform)
  switch_prob: [0.2, 1.0] # bang-bang sign-switch probability per sample (uniform)
  init_fraction: 0.9      # θ(0) uniform in this fraction of the joint limits
  init_speed: 0.3         # θ̇(0) uniform in ± this fraction of the no-load speed
  limit_margin: 0.25      # rad: guard band inside the joint limits
  lookahead: 4.0          # samples: guard acts on θ + lookahead·Δθ
  feedback:               # excitation=feedback (torque-driven arms): a computed-torque PD tracks random joint references
    amplitude: [0.003, 0.1]  # the patterns' amplitude, fraction of u_max (log-uniform per traj/joint)
    hold: [1, 5]          # hold time of the patterns' piecewise levels, samples (null: data.hold)
    speed: [0.02, 0.3]    # reference speed, fraction of the URDF velocity limit (log-uniform)
    bandwidth: [0.05, 0.5]  # omega*T of the PD (log-uniform per trajectory)
    dwell: [0, 20]        # samples at each reference goal
    spread: 1.0           # rad: theta(0) and the goals within the robot's theta0 +- spread (null: the whole band)

train:
  iterations: 3000        # phase 1: Adam on the one-step loss
  lr: 0.01
  lr_final: 1.0e-4        # cosine decay
  batch_size: 4096        # pairs (and windows) per Adam step; null: full batch
  lbfgs_iterations: 200   # phase 2: full-batch L-BFGS on the one-step loss (0: skip)
  multistep_iterations: 3000  # phase 3: Adam on one-step + weighted rollout loss (0: skip)
  multistep_lr: 3.0e-3
  multistep_horizon: ${robot.horizon}  # N_P: the rollout the NMPC makes (the robot's)
  multistep_weight: 1.0   # weight of the rollout term (mean over windows and steps)
  multistep_lbfgs_iterations: 0  # phase 4: full-batch L-BFGS on the phase-3 loss (0: skip)
  log_every: 500

eval:
  horizon: ${robot.horizon}  # N-step RMSE reported (N_P, the robot's)

output:
  checkpoint: null        # null: <run dir>/joint_mlp.pt

debug: false              # true: user errors (bad config values) show their traceback

hydra:
  job:
    chdir: false
  run:
    dir: outputs/pretrain/${nnmpc.now:%Y-%m-%d}/${nnmpc.now:%H-%M-%S-%f}_${nnmpc.pid:}
  sweep:
    dir: multirun/pretrain/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  help:
    app_name: nnmpc-pretrain
