"""The model-error guard (docs/model.md#model-error-guard): a loop that stays safe when the model is wrong.

Per robot, the guard keeps the identification errors e(k) = θ(k) − x̂(k) of the last ``window``
learned samples and their level

    ē(k) = mean over the window of max_i |e_i|        (rad)

It trips when ē exceeds ``bound`` and releases when ē falls below ``release`` · ``bound``
(hysteresis, so that it does not chatter at the bound). While tripped, for that robot:

- the adaptation is frozen (the law learns from a model that is failing only what makes it fail
  more: the weights stay as they were when it tripped, and the disturbance estimate keeps
  following the error);
- the plan may move at most ``radius`` · u_max per input and sample away from the last plan
  shifted by one sample (a trust region on the plan's change): the solver's plan is projected onto
  that box, so a wrong model cannot swing the inputs across their range from one sample to the next.

Each trip and release is an event of the sample (``model-error guard on: ...``); the metrics count
the samples spent tripped (``guard_samples``). Robots where the guard never trips run exactly as
without it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Annotated

import torch

from nnmpc.controller.guard import GuardContext, StepGuard
from nnmpc.mpc.objective import SolveResult
from nnmpc.params import checked, gt, int_ge, interval

__all__ = ["ModelErrorGuard"]


class ModelErrorGuard(StepGuard):
    """Freeze the adaptation and limit the plan's change while the prediction error is large.

    Args:
        bound: ē (rad) above which the guard trips, > 0.
        window: learned samples ē is averaged over, ≥ 1.
        release: the guard releases when ē < release · bound, in (0, 1].
        radius: the plan's largest change per sample while tripped, as a fraction of u_max, > 0
            (1: no limit beyond the input bounds).
        freeze: freeze the adaptation while tripped.
    """

    @checked("guard.")
    def __init__(self, bound: Annotated[float, gt(0, "rad")] = 0.02, window: Annotated[int, int_ge(1)] = 5,
                 release: Annotated[float, interval(0, 1, "0 < release <= 1", hi_open=False)] = 0.5,
                 radius: Annotated[float, gt(0, "(a fraction of u_max)")] = 0.1, freeze: bool = True):
        self.bound = float(bound)
        self.window = int(window)
        self.release = float(release)
        self.radius = float(radius)
        self.freeze = bool(freeze)
        self.reset()

    def reset(self) -> None:
        """Forget the error history and release every robot."""
        self.errors: torch.Tensor | None = None  # (B, window) max_i |e_i|, NaN: no sample yet
        self.tripped: torch.Tensor | None = None  # (B,) bool
        self.samples_tripped: torch.Tensor | None = None  # (B,) long

    def level(self) -> torch.Tensor:
        """ē (B,) rad: the mean of the window's errors (NaN before the first learned sample)."""
        assert self.errors is not None
        ok = torch.isfinite(self.errors)
        n = ok.sum(-1)
        total = torch.where(ok, self.errors, torch.zeros_like(self.errors)).sum(-1)
        return torch.where(n > 0, total / n.clamp_min(1), torch.full_like(total, math.nan))

    def check(self, ctx: GuardContext) -> None:
        """Take e(k) into the window, trip or release, freeze the tripped robots' adaptation."""
        err = ctx.error.abs().amax(-1)  # (B,) NaN where the transition was not learned from
        b = err.shape[0]
        if self.errors is None or self.errors.shape[0] != b:
            self.errors = torch.full((b, self.window), math.nan, dtype=err.dtype, device=err.device)
            self.tripped = torch.zeros(b, dtype=torch.bool, device=err.device)
            self.samples_tripped = torch.zeros(b, dtype=torch.long, device=err.device)
        assert self.tripped is not None and self.samples_tripped is not None
        seen = torch.isfinite(err)
        shifted = torch.cat([self.errors[:, 1:], err[:, None]], 1)
        self.errors = torch.where(seen[:, None], shifted, self.errors)
        level = self.level()
        trip = ~self.tripped & (level > self.bound)
        clear = self.tripped & (level < self.release * self.bound)
        for r in torch.nonzero(trip).flatten().tolist():
            ctx.events.append((r, f"model-error guard on: mean prediction error {float(level[r]):.3g} rad over "
                                  f"{self.window} samples > {self.bound:g} rad (adaptation frozen, plan change "
                                  f"limited to {self.radius:g} u_max)"))
        for r in torch.nonzero(clear).flatten().tolist():
            ctx.events.append((r, f"model-error guard off: mean prediction error {float(level[r]):.3g} rad"))
        self.tripped = (self.tripped | trip) & ~clear
        self.samples_tripped = self.samples_tripped + self.tripped.long()
        if self.freeze:
            ctx.state.frozen = self.tripped.clone()

    def limit(self, ctx: GuardContext, result: SolveResult) -> SolveResult:
        """Project the tripped robots' plans onto the trust region around the shifted last plan."""
        last = ctx.state.plan
        if self.tripped is None or last is None or ctx.u_max is None or not bool(self.tripped.any()):
            return result
        if last.shape != result.plan.shape:
            return result
        centre = torch.cat([last[:, 1:], last[:, -1:]], 1)  # the last plan shifted by one sample
        if ctx.u_max is None:
            return result
        width = self.radius * ctx.u_max.to(result.plan)
        plan = torch.where(self.tripped[:, None, None],
                           torch.minimum(torch.maximum(result.plan, centre - width), centre + width), result.plan)
        return replace(result, plan=plan, u=plan[:, 0])
