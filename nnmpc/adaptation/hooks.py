"""What the controller offers an online-adaptation optimizer beyond ``torch.optim.Optimizer``.

Any ``torch.optim.Optimizer`` over the model's :meth:`adaptable_parameters` works in the
controller's loop (``zero_grad(); one_step_loss(...).backward(); step()``). An optimizer that
needs more of the controller's context declares it by implementing these protocols (checked with
``isinstance``, nothing is probed by attribute name):

- :class:`UsesIdentificationError`: ``set_context(param, e=...)`` receives the identification
  error e(k) = θ(k) − x̂(k) (rows of ``param``) before each ``step()``, and ``skipped(param)``
  reports the rows the step skipped (the Lyapunov law, which needs e where it differs from Γ).
- :class:`ReportsAPosterioriError`: ``a_posteriori(param)`` returns (|ε|, λ|e|), the
  a-posteriori error and its bound of Theorem 1, for logging.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

__all__ = ["ReportsAPosterioriError", "UsesIdentificationError"]


@runtime_checkable
class UsesIdentificationError(Protocol):
    def set_context(self, param: torch.Tensor | None = None, *, e: torch.Tensor | None = None,
                    phi: torch.Tensor | None = None) -> None: ...

    def skipped(self, param: torch.Tensor) -> torch.Tensor | None: ...


@runtime_checkable
class ReportsAPosterioriError(Protocol):
    def a_posteriori(self, param: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None: ...
