# The model-error guard (docs/model.md#model-error-guard): while the mean of the last `window`
# samples' largest joint prediction error exceeds `bound`, freeze the adaptation and let the plan
# move at most `radius` u_max per sample; release below `release` x bound.
_target_: nnmpc.controller.ModelErrorGuard
bound: 0.02    # rad
window: 5      # samples
release: 0.5   # fraction of bound
radius: 0.1    # fraction of u_max per sample
freeze: true
