# Moving-object forecaster of the paper [16] (docs/model.md#object-predictors): MLP 9 → 10 tanh → 3 per object, random
# fixed hidden layer, output layer refitted by ridge least squares over the last N pairs.
_target_: nnmpc.predictors.moving_object.NNObjectPredictor
window: 100        # N, pairs in the sliding window
hidden: 10
input_scale: 0.3   # σ (m): inputs (s(k−1) − s(k), s(k−2) − s(k)) / σ
weight_gain: 1.0
bias_gain: 0.0
ridge: 1.0e-7
min_pairs: 20      # constant velocity until this many pairs exist
seed: 0
