# Baseline: Adam on the one-step loss ½ΣΓ², same loop as the Lyapunov law.
_target_: torch.optim.Adam
_partial_: true
lr: ${nnmpc.default:}
