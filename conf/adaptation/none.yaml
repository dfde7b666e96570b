# Baseline: frozen model (the optimizer's step changes nothing).
_target_: nnmpc.adaptation.FrozenOptimizer
_partial_: true
