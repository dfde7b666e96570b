# The hybrid prediction model (issue 20): the nominal rigid-body arm from the URDF, integrated with
# RK4 over T, plus one small residual MLP per joint whose output layer starts at zero (so the model
# is the nominal arm until adaptation learns the residual) and is adapted online like the joint
# MLPs'. The velocity is estimated from θ(k), θ(k-1), u(k-1) by shooting (nnmpc/predictors/hybrid.py).
_target_: nnmpc.predictors.factory.hybrid_model
_partial_: true
kind: hybrid
hidden: ${nnmpc.default:} # tanh units per joint's residual net (fixed random features, seeded)
substeps: ${nnmpc.default:} # RK4 steps per sample in the nominal prediction (the plant uses 10)
seed: ${nnmpc.default:}  # RNG seed of the residual's fixed hidden layer
velocity_iterations: ${nnmpc.default:} # Newton iterations of the velocity shooting
velocity_scale: ${nnmpc.default:} # θ̇ enters the residual scaled by this fraction of the URDF velocity limits
