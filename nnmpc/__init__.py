"""nnmpc: adaptive neural nonlinear MPC for robot arms (Toshani & Farrokhi 2014), in PyTorch.

``nnmpc.run(overrides)`` runs an experiment and returns its results (see :mod:`nnmpc.api`);
``nnmpc.__version__`` is the installed version. Importing ``nnmpc`` loads nothing heavy: torch
and the rest load on first use.
"""

from __future__ import annotations

from importlib import metadata
from typing import TYPE_CHECKING, Any

try:
    __version__ = metadata.version("nnmpc")
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

if TYPE_CHECKING:
    from nnmpc.api import RunResult, compose, run

__all__ = ["RunResult", "__version__", "compose", "run"]


def __getattr__(name: str) -> Any:
    if name in ("run", "compose", "RunResult"):
        from nnmpc import api  # on first use: ``import nnmpc`` loads neither torch nor Hydra

        return getattr(api, name)
    raise AttributeError(f"module 'nnmpc' has no attribute {name!r}")
