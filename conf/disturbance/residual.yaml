# Offset-free MPC with an output offset in the model's target units (angle or increment).
_target_: nnmpc.estimation.OutputResidual
weights: prior
filter: 0.0
noise_scale: 1.5          # target units: 1.5 leaves K close to 1
window: 16
