# The input disturbance estimate computed with the adapted output weights (posterior): it explains
# what the law left, so the law and the estimate do not both explain the same error
# (docs/model.md#disturbance). The pair for conf/adaptation/lyapunov_residual.yaml.
defaults:
  - input
  - _self_
weights: posterior
