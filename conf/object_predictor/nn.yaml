# Moving-object forecaster of the paper [16] (docs/model.md#object-predictors): MLP 9 → 10 tanh → 3 per object, random
# fixed hidden layer, output layer refitted by ridge least squares over the last N pairs.
_target_: nnmpc.predictors.moving_object.NNObjectPredictor
window: ${nnmpc.default:} # N, pairs in the sliding window
hidden: ${nnmpc.default:}
input_scale: ${nnmpc.default:} # σ (m): inputs (s(k−1) − s(k), s(k−2) − s(k)) / σ
weight_gain: ${nnmpc.default:}
bias_gain: ${nnmpc.default:}
ridge: ${nnmpc.default:}
min_pairs: ${nnmpc.default:} # constant velocity until this many pairs exist
seed: ${nnmpc.default:}
