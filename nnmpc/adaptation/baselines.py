"""Baselines of the Lyapunov law in the same ``zero_grad(); loss.backward(); step()`` loop:
torch's own SGD and Adam (``conf/adaptation/sgd.yaml``, ``adam.yaml`` target them directly) and
:class:`FrozenOptimizer` (``adaptation=none``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch

__all__ = ["FrozenOptimizer"]


class FrozenOptimizer(torch.optim.Optimizer):
    """An optimizer whose ``step`` changes nothing: the ``adaptation=none`` baseline."""

    def __init__(self, params: Iterable[torch.Tensor] | Iterable[dict[str, Any]]) -> None:
        super().__init__(params, {})

    @torch.no_grad()
    def step(self, closure: Callable[[], torch.Tensor] | None = None) -> torch.Tensor | None:  # type: ignore[override]
        if closure is not None:
            with torch.enable_grad():
                return closure()
        return None
