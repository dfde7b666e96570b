"""State estimation on the controller side: the disturbance estimate of offset-free MPC
(:mod:`~nnmpc.estimation.disturbance`) and the input offset that reproduces a transition
(:mod:`~nnmpc.estimation.input_offset`)."""

from nnmpc.estimation.disturbance import (
    DisturbanceEstimator,
    InputDisturbance,
    NoDisturbance,
    OutputResidual,
    Transition,
    noise_adaptive_gain,
)
from nnmpc.estimation.input_offset import solve_input_offset

__all__ = [
    "DisturbanceEstimator",
    "InputDisturbance",
    "NoDisturbance",
    "OutputResidual",
    "Transition",
    "noise_adaptive_gain",
    "solve_input_offset",
]
