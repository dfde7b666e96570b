# Online adaptation of the joint predictors' output layers: the paper's Lyapunov law
# [24], [25], [49] (docs/model.md#adaptation). Partial: the controller supplies params (the output layers).
_target_: nnmpc.adaptation.LyapunovOptimizer
_partial_: true
lam: ${nnmpc.default:} # λ_i, 0 < λ < 1 (scalar, or one per joint)
eta: ${nnmpc.default:} # η_i > 0, keeps the denominator of Ψ away from 0 [49]
max_error: ${nnmpc.default:} # rows with |e| or |Γ| above this (or non-finite) are skipped and counted
