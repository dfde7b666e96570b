# Open-loop voltage profile: piecewise-constant steps, one row per joint voltage (V).
_target_: nnmpc.scenarios.profiles.StepVoltageProfile
times: [0.0, 5.0, 10.0, 15.0]          # s, start of each step
voltages:                              # (len(times), n_joints) V
  - [12.0, 6.0, -4.0, 3.0]
  - [-12.0, 10.0, 4.0, -3.0]
  - [0.0, -6.0, 6.0, 6.0]
  - [6.0, 0.0, 0.0, -6.0]
