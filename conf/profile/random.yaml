# Open-loop voltage profile: seeded random piecewise-constant voltages within +-amplitude.
_target_: nnmpc.scenarios.profiles.RandomVoltageProfile
amplitude: 24.0     # V
hold: 2.0           # s each level is held
seed: 0
