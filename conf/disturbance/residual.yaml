# Offset-free MPC with an output offset in the model's target units (angle or increment).
_target_: nnmpc.estimation.OutputResidual
weights: ${nnmpc.default:}
filter: ${nnmpc.default:}
noise_scale: ${nnmpc.default:} # target units: 1.5 leaves K close to 1
window: ${nnmpc.default:}
