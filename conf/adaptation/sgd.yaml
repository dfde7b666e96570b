# Baseline: plain SGD on the one-step loss ½ΣΓ², same loop as the Lyapunov law.
_target_: torch.optim.SGD
_partial_: true
lr: 0.05
