# Baseline: Adam on the one-step loss ½ΣΓ², same loop as the Lyapunov law.
_target_: nnmpc.adaptation.lyapunov.make_adaptation
_partial_: true
name: adam
lr: 0.001
