"""The adaptive neuro-predictive controller: everything on the controller side of the loop.

- :mod:`~nnmpc.controller.types`: what it receives (:class:`Measurement`) and returns
  (:class:`ControlStep`) at each sample.
- :mod:`~nnmpc.controller.state`: what it remembers between samples (:class:`ControllerState`).
- :mod:`~nnmpc.controller.adapt`: one adaptation step of the model's output layers.
- :mod:`~nnmpc.controller.guard`: the seam for a component that watches the model's error
  between adaptation and the solve (:class:`StepGuard`);
  :mod:`~nnmpc.controller.model_error_guard`: :class:`ModelErrorGuard`, which freezes the
  adaptation and limits the plan's change while the prediction error is large.
- :mod:`~nnmpc.controller.controller`: :class:`NeuroPredictiveController`, whose ``step`` is
  gate → estimate → adapt → forecast → solve.
"""

from nnmpc.controller.controller import NeuroPredictiveController
from nnmpc.controller.guard import GuardContext, StepGuard
from nnmpc.controller.model_error_guard import ModelErrorGuard
from nnmpc.controller.state import ControllerState
from nnmpc.controller.types import ControlStep, Measurement

__all__ = ["ControlStep", "ControllerState", "GuardContext", "Measurement", "ModelErrorGuard",
           "NeuroPredictiveController", "StepGuard"]
