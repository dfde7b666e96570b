"""State estimation on the controller side: the disturbance estimate of offset-free MPC."""

from nnmpc.estimation.disturbance import (
    DisturbanceEstimator,
    InputDisturbance,
    NoDisturbance,
    OutputResidual,
    Transition,
    noise_adaptive_gain,
)

__all__ = [
    "DisturbanceEstimator",
    "InputDisturbance",
    "NoDisturbance",
    "OutputResidual",
    "Transition",
    "noise_adaptive_gain",
]
