# The paper: no disturbance estimate.
_target_: nnmpc.estimation.NoDisturbance
