"""One adaptation step of the joint predictor's output layers on the new measurement
(docs/model.md#adaptation): the Lyapunov law or any ``torch.optim.Optimizer`` in a plain
``loss.backward(); opt.step()``, per robot, with the robots that must not learn left untouched
(:mod:`nnmpc.adaptation.hooks` for what else the optimizer may use)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch

from nnmpc.adaptation.hooks import ReportsAPosterioriError, UsesIdentificationError
from nnmpc.controller.state import ControllerState
from nnmpc.predictors.base import JointPredictionModel

__all__ = ["Adaptation", "adapt_output_layers", "rows_of"]

log = logging.getLogger(__name__)


def rows_of(mask: torch.Tensor) -> list[int]:
    """The indices where ``mask`` (B,) is true."""
    return [int(i) for i in torch.nonzero(mask).flatten()]


@dataclass
class Adaptation:
    """What one adaptation step did (batch rows = robots).

    ete: EᵀE (B,) (NaN where not learned from). error: e = θ(k) − x̂(k) (B, n) rad (NaN
    likewise). skipped: (B,) long, joint rows whose update was skipped. eps, bound: |ε| and λ|e|
    (B, n) of Theorem 1 when the optimizer reports them, else None. time: s.
    """

    ete: torch.Tensor
    error: torch.Tensor
    skipped: torch.Tensor
    eps: torch.Tensor | None = None
    bound: torch.Tensor | None = None
    time: float = 0.0


def _restore(params: list[torch.nn.Parameter], backup: list[torch.Tensor], learn: torch.Tensor,
             skipped: torch.Tensor, n: int, k: int) -> torch.Tensor:
    """Per-instance weights of the robots not learning back to ``backup``, and of those whose
    weights became non-finite (their ``n`` rows counted as skipped); a shared weight that became
    non-finite is restored for all. Returns the skipped rows (B,)."""
    batch = learn.shape[0]
    with torch.no_grad():
        for p, b in zip(params, backup, strict=True):
            if p.shape[0] == batch:  # per-instance rows
                broken = learn & ~torch.isfinite(p).flatten(1).all(-1)
                if bool(broken.any()):
                    log.warning("adaptation: non-finite weights at sample %d for robot(s) %s; reverted", k,
                                rows_of(broken))
                    skipped = torch.where(broken, n, skipped)
                restore = (~learn | broken).view(-1, *([1] * (p.dim() - 1)))
                p.copy_(torch.where(restore, b, p))
            elif not bool(torch.isfinite(p).all()):
                p.copy_(b)
                skipped = torch.where(learn, n, skipped)
    return skipped


def _a_posteriori(opt: torch.optim.Optimizer, param: torch.Tensor, e: torch.Tensor, learn: torch.Tensor
                  ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """|ε|, λ|e| (B, n) of Theorem 1 from an optimizer that reports them (NaN where not learned)."""
    if not isinstance(opt, ReportsAPosterioriError):
        return None, None
    out = opt.a_posteriori(param)
    if out is None or out[0].numel() != e.numel():
        return None, None
    eps, bound = (x.reshape(e.shape) for x in out)
    nan = torch.full_like(e, math.nan)
    return torch.where(learn[:, None], eps, nan), torch.where(learn[:, None], bound, nan)


def adapt_output_layers(model: JointPredictionModel, opt: torch.optim.Optimizer | None,
                        params: list[torch.nn.Parameter], state: ControllerState, theta: torch.Tensor,
                        rows: torch.Tensor, max_error: float) -> Adaptation:
    """One step on θ(k) (B, n) for the ``rows`` (B,) robots whose last three measurements are
    valid, from the transition θ(k−2), θ(k−1), u(k−1)[, u(k−2)] in ``state`` and its prediction
    x̂(k). A robot whose error e = θ(k) − x̂(k) is non-finite or above ``max_error`` (rad) is not
    learned from (its rows counted as skipped), nor is one whose weights the step made
    non-finite (reverted)."""
    assert state.prediction is not None and state.theta_1 is not None and state.theta_2 is not None
    assert state.u_1 is not None
    e = theta - state.prediction
    nan = torch.full_like(e[:, 0], math.nan)
    ete = torch.where(rows, (e * e).sum(-1), nan)
    out = Adaptation(ete, torch.where(rows[:, None], e, nan[:, None]),
                     torch.zeros(theta.shape[0], dtype=torch.long, device=theta.device))
    n = theta.shape[1]
    if opt is None or not params or not bool(rows.any()):
        return out
    bad = rows & (~torch.isfinite(e).all(-1) | (e.abs().amax(-1) > max_error))
    if bool(bad.any()):
        log.warning("adaptation: identification error at sample %d is non-finite or above max_error=%g for "
                    "robot(s) %s; their update is skipped", state.k, max_error, rows_of(bad))
        out.skipped = torch.where(bad, n, out.skipped)
    learn = rows & ~bad
    if not bool(learn.any()):
        return out
    u_2 = (state.u_2 if state.u_2 is not None else torch.zeros_like(state.u_1)) if model.uses_previous_input else None
    loss = model.one_step_loss(torch.where(learn[:, None], theta, state.prediction), state.theta_1, state.theta_2,
                               state.u_1, u_2)
    if not torch.isfinite(loss):
        log.warning("adaptation: non-finite one-step loss at sample %d, update skipped", state.k)
        out.skipped = torch.where(learn, n, out.skipped)
        return out
    backup = [p.detach().clone() for p in params]
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if isinstance(opt, UsesIdentificationError):
        safe_e = torch.where(learn[:, None], e, torch.zeros_like(e))
        opt.set_context(params[0], e=safe_e.reshape(params[0].shape[:-1]))
    opt.step()
    if isinstance(opt, UsesIdentificationError):
        law = opt.skipped(params[0])
        if law is not None:
            out.skipped = out.skipped + law.reshape(theta.shape[0], -1).sum(-1).to(out.skipped.dtype) * learn
    out.skipped = _restore(params, backup, learn, out.skipped, n, state.k)
    out.eps, out.bound = _a_posteriori(opt, params[0], e, learn)
    return out
