# No model-error guard: the controller applies every solve as it is (the paper).
_target_: nnmpc.controller.StepGuard
