# The learned joint predictor (docs/model.md#joint-predictors): the packaged pretrained checkpoint unless one is named.
_target_: nnmpc.predictors.factory.learned_model
_partial_: true        # robot and sample time come at run time
kind: learned
checkpoint: ${nnmpc.default:} # path to a checkpoint from nnmpc-pretrain; null: the packaged one
target: ${nnmpc.default:} # assert the checkpoint's output target (angle | increment); null: any
