"""The seam between adaptation and the solve: a component that watches the model's measured
prediction error per robot (a model-error guard) may freeze a robot's adaptation, limit how much
its plan may change, and log events. The controller calls :meth:`StepGuard.check` after the
estimate and the adaptation of sample k and before the forecast and the solve, and
:meth:`StepGuard.limit` on the solver's result before its first input is applied. The default
guard does nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from nnmpc.controller.state import ControllerState
from nnmpc.mpc.objective import SolveResult

__all__ = ["GuardContext", "StepGuard"]


@dataclass
class GuardContext:
    """What a guard sees at sample k (batch rows = robots).

    Attributes:
        k: the sample. theta: θ(k) (B, n) rad as the NMPC uses it (a held robot's estimate).
        error: the identification error θ(k) − x̂(k) (B, n) rad of the robots whose transition
            was learned from (NaN elsewhere). held: (B,) the measurement was replaced.
        state: the controller's memory: ``state.plan`` is the warm start (the last plan), and a
            guard sets ``state.frozen`` (B,) bool to skip those robots' next adaptation updates.
        events: (robot row, text) to log with the sample's other events.
        u_max: the input bounds (n,) (V or N m).
    """

    k: int
    theta: torch.Tensor
    error: torch.Tensor
    held: torch.Tensor
    state: ControllerState
    events: list[tuple[int, str]] = field(default_factory=list)
    u_max: torch.Tensor | None = None


class StepGuard:
    """The default guard: it changes nothing. Subclass and override any method."""

    def reset(self) -> None:
        """Forget what was watched (the controller's :meth:`reset` calls it)."""

    def check(self, ctx: GuardContext) -> None:
        """Before the solve of sample ``ctx.k``."""

    def limit(self, ctx: GuardContext, result: SolveResult) -> SolveResult:
        """The solver's result to apply (its ``plan`` and ``u``), e.g. with a limited change. A
        guard that changes the plan leaves ``result.prediction`` and ``cost`` those of the
        solver's plan (the controller predicts x̂(k+1) from the ``u`` returned)."""
        return result
