# Ablation: the true plant as the prediction model (its state and parameters are read from the
# plant), to separate model error from control error. No adaptation happens with it.
_target_: nnmpc.predictors.factory.oracle_model
_partial_: true
kind: oracle
substeps: ${nnmpc.default:} # RK4 steps per sample in the prediction (the plant uses 10)
