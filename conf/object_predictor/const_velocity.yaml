# Baseline forecaster: constant velocity, ŝ(k+j) = s(k) + j (s(k) − s(k−1)).
_target_: nnmpc.predictors.moving_object.ConstantVelocityPredictor
