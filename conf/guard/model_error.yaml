# The model-error guard (docs/model.md#model-error-guard): while the mean of the last `window`
# samples' largest joint prediction error exceeds `bound`, freeze the adaptation and let the plan
# move at most `radius` u_max per sample; release below `release` x bound.
_target_: nnmpc.controller.ModelErrorGuard
bound: ${nnmpc.default:}    # rad
window: ${nnmpc.default:}   # samples
release: ${nnmpc.default:}  # fraction of bound
radius: ${nnmpc.default:}   # fraction of u_max per sample
freeze: ${nnmpc.default:}
