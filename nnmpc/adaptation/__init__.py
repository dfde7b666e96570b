"""Online adaptation of the joint predictors' output layers: the paper's Lyapunov law as a
``torch.optim.Optimizer``, its baselines, and the controller's hooks."""

from collections.abc import Callable, Iterable
from typing import Any

import torch

from nnmpc.adaptation.baselines import FrozenOptimizer
from nnmpc.adaptation.hooks import ReportsAPosterioriError, UsesIdentificationError
from nnmpc.adaptation.lyapunov import LyapunovOptimizer, lyapunov_update

__all__ = [
    "ADAPTATIONS",
    "FrozenOptimizer",
    "LyapunovOptimizer",
    "ReportsAPosterioriError",
    "UsesIdentificationError",
    "lyapunov_update",
    "make_adaptation",
]

#: the adaptations of ``conf/adaptation/`` by name, with their default options (for scripts)
ADAPTATIONS: dict[str, tuple[Callable[..., torch.optim.Optimizer], dict[str, Any]]] = {
    "lyapunov": (LyapunovOptimizer, {}),
    "sgd": (torch.optim.SGD, {"lr": 0.05}),
    "adam": (torch.optim.Adam, {"lr": 1e-3}),
    "none": (FrozenOptimizer, {}),
}


def make_adaptation(name: str, params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
                    **kw: Any) -> torch.optim.Optimizer:
    """The adaptation optimizer ``name`` (``lyapunov``, ``sgd``, ``adam``, ``none``) over
    ``params`` (the output layers), as its config builds it; ``kw`` override its options."""
    if name not in ADAPTATIONS:
        raise ValueError(f"adaptation={name!r} is invalid: allowed one of {sorted(ADAPTATIONS)}")
    cls, defaults = ADAPTATIONS[name]
    if cls is FrozenOptimizer and kw:
        raise ValueError(f"adaptation 'none' takes no options, got {sorted(kw)}")
    return cls(list(params), **{**defaults, **kw})
