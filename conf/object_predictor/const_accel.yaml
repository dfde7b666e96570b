# Baseline forecaster: constant acceleration, ŝ(k+1) = 3 s(k) − 3 s(k−1) + s(k−2).
_target_: nnmpc.predictors.moving_object.ConstantAccelerationPredictor
