# Baseline: frozen model (the optimizer's step changes nothing).
_target_: nnmpc.adaptation.lyapunov.make_adaptation
_partial_: true
name: none
