"""Fitting the joint predictor to excitation data (docs/model.md#pretraining) and its errors.

:func:`fit` fits all weights in phases:

1. Adam on the one-step loss ½·mean Σ_i (x_i − x̂_i)², ``iterations`` steps, cosine decay
   lr → lr_final, minibatches of ``batch_size`` pairs (None: full batch);
2. ``lbfgs_iterations`` of full-batch L-BFGS on the same loss (0: skip);
3. ``multistep_iterations`` of Adam (lr ``multistep_lr``, cosine to 1 %) on the one-step loss
   plus ``multistep_weight`` × ½·mean over windows and steps of the squared
   ``multistep_horizon``-step rollout error (Σ over joints);
4. ``multistep_lbfgs_iterations`` of full-batch L-BFGS on that combined loss (0: skip).

The ranges of the ``train.*`` keys of ``conf/pretrain.yaml`` are :class:`FitOptions`'s.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

import torch

from nnmpc.params import ge, gt, int_ge
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from train.data import EXCITATION_KINDS, Trajectories, Windows, horizon_windows, one_step_pairs

log = logging.getLogger(__name__)

Index = torch.Tensor | slice


@dataclass(frozen=True)
class FitOptions:
    """The phases of :func:`fit` (see the module docstring; the ``train.*`` keys)."""

    iterations: Annotated[int, int_ge(1)]
    lr: Annotated[float, gt(0)]
    lr_final: Annotated[float, gt(0)]
    batch_size: Annotated[int | None, int_ge(1, "(or null: full batch)")]
    lbfgs_iterations: Annotated[int, int_ge(0, "(0: skip)")]
    multistep_iterations: Annotated[int, int_ge(0, "(0: skip)")]
    multistep_lr: Annotated[float, gt(0)]
    multistep_horizon: Annotated[int, int_ge(1)]
    multistep_weight: Annotated[float, ge(0)]
    log_every: Annotated[int, int_ge(1)] = 200
    multistep_lbfgs_iterations: Annotated[int, int_ge(0, "(0: skip)")] = 0


class _Fit:
    """The data, the generator and the progress history of one :func:`fit`."""

    def __init__(self, model: JointMLPPredictor, train: Trajectories, val: Trajectories, seed: int):
        self.model = model
        self.g = torch.Generator().manual_seed(seed)
        dt = model.W1.dtype
        self.th, self.tp, self.v, self.vp, nxt = (t.to(dt) for t in one_step_pairs(train))
        self.x = model.target_of(nxt, self.th)
        self.val = tuple(t.to(dt) for t in one_step_pairs(val))
        self.m = self.th.shape[0]
        self.history: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()

    def batch(self, size: int | None, total: int) -> Index:
        if size is None or size >= total:
            return slice(None)
        return torch.randint(0, total, (size,), generator=self.g)

    def one_step_loss(self, idx: Index) -> torch.Tensor:
        x_hat = self.model.output(self.th[idx], self.tp[idx], self.v[idx], self.vp[idx])
        return 0.5 * (self.x[idx] - x_hat).pow(2).sum(-1).mean()

    def record(self, phase: str, it: int, total: int, loss: torch.Tensor, lr_now: float) -> None:
        val_th, val_tp, val_v, val_vp, val_nxt = self.val
        with torch.no_grad():
            val_rmse = (self.model.step(val_th, val_tp, val_v, val_vp) - val_nxt).pow(2).mean().sqrt()
        rec = {"phase": phase, "iteration": it, "loss": float(loss.detach()), "val_one_step_rmse": float(val_rmse),
               "lr": lr_now, "seconds": time.perf_counter() - self.t0}
        self.history.append(rec)
        log.info("%-9s %5d/%d  loss %.3e  val one-step RMSE %.3e rad  lr %.1e  %.0f s", phase, it, total,
                 rec["loss"], rec["val_one_step_rmse"], lr_now, rec["seconds"])

    def adam(self, phase: str, iterations: int, lr: float, lr_final: float, loss_fn: Callable[[], torch.Tensor],
             log_every: int) -> None:
        """``iterations`` Adam steps on ``loss_fn()`` (a fresh minibatch each), cosine lr → lr_final."""
        opt = torch.optim.Adam(self.model.parameters(), lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(iterations, 1), eta_min=lr_final)
        for it in range(1, iterations + 1):
            loss = loss_fn()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if it % log_every == 0 or it == iterations:
                self.record(phase, it, iterations, loss, float(sched.get_last_lr()[0]))

    def lbfgs(self, phase: str, n_iter: int, loss_fn: Callable[[], torch.Tensor]) -> None:
        """Full-batch strong-Wolfe L-BFGS, ``n_iter`` iterations in one call."""
        lbfgs = torch.optim.LBFGS([p for p in self.model.parameters() if p.requires_grad], lr=1.0, max_iter=n_iter,
                                  history_size=50, line_search_fn="strong_wolfe", tolerance_grad=1e-12,
                                  tolerance_change=1e-15)

        def closure() -> torch.Tensor:
            lbfgs.zero_grad(set_to_none=True)
            loss = loss_fn()
            loss.backward()
            return loss

        lbfgs.step(closure)
        with torch.no_grad():
            loss = loss_fn()
        self.record(phase, n_iter, n_iter, loss, 1.0)


def fit(model: JointMLPPredictor, train: Trajectories, val: Trajectories, options: FitOptions | None = None, *,
        seed: int, **values: Any) -> list[dict[str, float]]:
    """Fit all weights in phases (see the module docstring); returns the progress history.

    ``options``: a :class:`FitOptions`, or its fields as keyword ``values``; ``seed``: the
    minibatches' generator."""
    o = options if options is not None else FitOptions(**values)
    run = _Fit(model, train, val, seed)
    run.adam("adam", o.iterations, o.lr, o.lr_final, lambda: run.one_step_loss(run.batch(o.batch_size, run.m)),
             o.log_every)
    if o.lbfgs_iterations > 0:
        run.lbfgs("lbfgs", o.lbfgs_iterations, lambda: run.one_step_loss(slice(None)))
    if o.multistep_weight <= 0 or (o.multistep_iterations <= 0 and o.multistep_lbfgs_iterations <= 0):
        return run.history
    win = Windows(*(t.to(model.W1.dtype) for t in horizon_windows(train, o.multistep_horizon)))
    mw = win.theta.shape[0]

    def multistep_loss(widx: Index, idx: Index) -> torch.Tensor:
        roll = model.rollout(win.theta[widx], win.theta_prev[widx], win.inputs[widx], win.u_prev[widx])
        rollout_term = 0.5 * (roll - win.future[widx]).pow(2).sum(-1).mean()
        return run.one_step_loss(idx) + o.multistep_weight * rollout_term

    if o.multistep_iterations > 0:
        run.adam("multistep", o.multistep_iterations, o.multistep_lr, o.multistep_lr / 100,
                 lambda: multistep_loss(run.batch(o.batch_size, mw), run.batch(o.batch_size, run.m)), o.log_every)
    if o.multistep_lbfgs_iterations > 0:
        run.lbfgs("ms-lbfgs", o.multistep_lbfgs_iterations, lambda: multistep_loss(slice(None), slice(None)))
    return run.history


@torch.no_grad()
def evaluate(model: JointMLPPredictor, data: Trajectories, horizon: int) -> dict[str, list[float]]:
    """One-step and ``horizon``-step RMSE per joint (rad); the N-step error is that of the last
    prediction of every window (θ̂(k+H) − θ(k+H)), over all windows. u(k−1) is passed to every
    model (one without it ignores it)."""
    dt = model.W1.dtype
    th, tp, v, vp, nxt = (t.to(dt) for t in one_step_pairs(data))
    one = model.step(th, tp, v, vp) - nxt
    theta, theta_prev, inputs, u_prev, future = (t.to(dt) for t in horizon_windows(data, horizon))
    err = model.rollout(theta, theta_prev, inputs, u_prev) - future
    return {
        "one_step_rmse": one.pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse": err[:, -1].pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse_all_steps": err.pow(2).mean((0, 1)).sqrt().tolist(),
    }


def evaluate_by_kind(
    model: JointMLPPredictor, data: Trajectories, horizon: int
) -> dict[str, dict[str, list[float]]]:
    """:func:`evaluate` on all of ``data`` (key ``"all"``) and on each excitation kind in it."""
    out = {"all": evaluate(model, data, horizon)}
    if data.kind is not None:
        for name in EXCITATION_KINDS:
            part = data.of_kind(name)
            if part.n_traj:
                out[name] = evaluate(model, part, horizon)
    return out


def format_table(metrics: dict[str, list[float]], horizon: int) -> str:
    """The per-joint RMSE table (rad)."""
    n = len(metrics["one_step_rmse"])
    head = "joint       " + "".join(f"{i + 1:>11d}" for i in range(n))
    rows = [head]
    for key, label in (("one_step_rmse", "1-step"), (f"{horizon}_step_rmse", f"{horizon}-step")):
        rows.append(f"{label + ' RMSE':<12}" + "".join(f"{v:11.2e}" for v in metrics[key]))
    return "\n".join(rows)
