# Online adaptation of the joint predictors' output layers: the paper's Lyapunov law
# [24], [25], [49] (docs/model.md#adaptation). Partial: the controller supplies params (the output layers).
_target_: nnmpc.adaptation.LyapunovOptimizer
_partial_: true
lam: 0.9          # λ_i, 0 < λ < 1 (scalar, or one per joint)
eta: 0.01         # η_i > 0, keeps the denominator of Ψ away from 0 [49]
max_error: 1000.0 # rows with |e| or |Γ| above this (or non-finite) are skipped and counted
