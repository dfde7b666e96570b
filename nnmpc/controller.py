"""The adaptive neuro-predictive controller: everything on the controller side of the loop.

At each sample k it receives a :class:`Measurement` (joint angles and object positions, nothing
else) for B robots, and in order (docs/model.md#overview, #disturbance, #adaptation,
#object-predictors, #nmpc):

1. estimates the disturbance from the last measured transition (offset-free MPC,
   :mod:`nnmpc.estimation.disturbance`) and adapts the joint predictor's output layers on the new
   measurement (the Lyapunov law or any ``torch.optim.Optimizer``, in a plain
   ``loss.backward(); opt.step()`` loop; :mod:`nnmpc.adaptation.hooks` for what else it may use);
2. updates the moving-object forecasters and forecasts N_P samples ahead;
3. builds the NMPC problem (:class:`~nnmpc.mpc.task.ControlTask`) and solves it, warm-started
   from its previous plan;
4. returns the first input u(k).

It is built from a solver (whose objective holds the model, the arm's kinematics and the cost)
and the task; it holds no reference to the plant or to the robot's dynamic parameters. Every
decision is per robot: one robot's missing or rejected measurement, skipped adaptation row,
unusable disturbance estimate or solver fallback never changes what another robot does.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import torch

from nnmpc.adaptation.hooks import ReportsAPosterioriError, UsesIdentificationError
from nnmpc.estimation.disturbance import DisturbanceEstimator, NoDisturbance, Transition
from nnmpc.mpc.objective import SolveResult
from nnmpc.mpc.solvers.base import Solver
from nnmpc.mpc.task import ControlTask
from nnmpc.predictors.moving_object import ObjectPredictor

__all__ = ["ControlStep", "Measurement", "NeuroPredictiveController"]

log = logging.getLogger(__name__)


@dataclass
class Measurement:
    """What the sensors report at sample k.

    t: time, s. theta: joint angles (B, n) rad (a row with NaN: not measured this sample).
    objects: positions of the forecast objects (B, n_obj, 3) m (NaN rows: not measured), or None.
    """

    t: float
    theta: torch.Tensor
    objects: torch.Tensor | None = None


@dataclass
class ControlStep:
    """The controller's output and diagnostics for one sample (batch rows = robots).

    u: the input to apply (B, n). held: (B,) the measurement was missing or rejected and the
    model's estimate was used. ete: (B,) EᵀE = Σ e² of the identification error (NaN before the
    first prediction or for a held robot). adapt_skipped: (B,) joint rows whose adaptation
    update was skipped. a_posteriori_error, error_bound: |ε| and λ|e| (B, n) of Theorem 1 when
    the adaptation reports them, else None.
    """

    u: torch.Tensor
    solve: SolveResult
    desired: torch.Tensor
    object_forecast: torch.Tensor | None
    theta_estimate: torch.Tensor
    held: torch.Tensor
    prediction_next: torch.Tensor
    ete: torch.Tensor
    adapt_skipped: torch.Tensor
    a_posteriori_error: torch.Tensor | None = None
    error_bound: torch.Tensor | None = None
    adapt_time: float = 0.0
    forecast_time: float = 0.0
    events: list[tuple[int, str]] = field(default_factory=list)

    @property
    def v_star(self) -> torch.Tensor:
        """V*(k) of [18]/[26] per robot (B,): the optimal cost plus F = EᵀE."""
        return self.solve.cost + torch.nan_to_num(self.ete, nan=0.0)


class NeuroPredictiveController:
    """Adaptive NMPC for B robots.

    Args:
        solver: the NMPC solver; its objective holds the joint prediction model (one instance,
            or B per-instance adapted ones), the kinematics, the cost, N_P and N_C.
        task: the control task (reference or target, static boxes, sphere radii, T).
        adaptation: optimizer over the model's :meth:`adaptable_parameters`, or None.
        forecaster: forecaster of the measured moving objects, or None.
        disturbance: the disturbance estimator (default: none).
        max_error: an identification error |e| above this (rad), or a non-finite one, is not
            learned from: that robot's adaptation update is skipped and counted.
        measurement_gate: a measured angle that jumped more than this (rad) since the last
            estimate (more than the motors can move in one sample) is treated as missing for the
            NMPC (the estimate is held); at most ``max_rejections`` samples in a row per robot.

    Adaptation (and the disturbance estimate) learn only from transitions whose three
    measurements θ(k−2), θ(k−1), θ(k) were all valid (not missing, not rejected by the gate,
    not held) and whose inputs were applied as commanded (finite and within ±u_max, so the
    plant did not clip them).
    """

    def __init__(self, solver: Solver, task: ControlTask, adaptation: torch.optim.Optimizer | None = None,
                 forecaster: ObjectPredictor | None = None, disturbance: DisturbanceEstimator | None = None,
                 max_error: float = 1.0, measurement_gate: float = 2.0, max_rejections: int = 2):
        for key, value in (("max_error", max_error), ("measurement_gate", measurement_gate)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"controller.{key}={value!r} is invalid: allowed > 0 rad")
        if int(max_rejections) != max_rejections or max_rejections < 0:
            raise ValueError(f"controller.max_rejections={max_rejections!r} is invalid: allowed an integer >= 0")
        self.solver = solver
        self.objective = solver.objective
        self.model = self.objective.model
        self.kinematics = self.objective.rollout.kinematics
        self.task = task
        self.adaptation = adaptation
        self.forecaster = forecaster
        self._params = list(self.model.adaptable_parameters())
        self.disturbance = (disturbance or NoDisturbance()).attach(self.model, solver.u_max)
        self.sample_time = float(task.sample_time)
        self.horizon = self.objective.horizon
        self.dtype = solver.dtype
        self.max_error = float(max_error)
        self.measurement_gate = float(measurement_gate)
        self.max_rejections = int(max_rejections)
        self.reset()

    def reset(self) -> None:
        """Forget the history (not the model's weights)."""
        self.k = 0
        self.theta_1: torch.Tensor | None = None  # θ(k−1) measured (B, n); ok_1: it was valid
        self.theta_2: torch.Tensor | None = None
        self.ok_1: torch.Tensor | None = None
        self.ok_2: torch.Tensor | None = None
        self.u_1: torch.Tensor | None = None  # u(k−1), u(k−2) applied (B, n)
        self.u_2: torch.Tensor | None = None
        self.u_ok_1: torch.Tensor | None = None  # (B,) u(k−1), u(k−2) were applied unclipped
        self.u_ok_2: torch.Tensor | None = None
        self.estimate: torch.Tensor | None = None  # θ used by the NMPC at k−1
        self.prediction: torch.Tensor | None = None  # x̂(k) predicted at k−1
        self.plan: torch.Tensor | None = None
        self.rejections: torch.Tensor | None = None
        self.adapt_skipped_total = 0
        self.measurement_holds = 0
        self.disturbance.reset()
        if self.forecaster is not None:
            self.forecaster.reset()

    @property
    def offset(self) -> torch.Tensor | None:
        """The disturbance offset d(k) applied now (B, n), or None."""
        return self.disturbance.offset

    def _u_prev(self, u: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor | None:
        """u(k−1) for models that take it (zeros before the first sample), else None."""
        if not self.model.uses_previous_input:
            return None
        return u if u is not None else torch.zeros_like(like)

    # ------------------------------------------------------------------ adaptation
    def _adapt(self, theta: torch.Tensor, rows: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """One adaptation step on θ(k) for the ``rows`` (B,) robots whose last three
        measurements are valid. Returns EᵀE (B,) (NaN elsewhere), the skipped joint rows per
        robot (B,), and |ε|, λ|e| (B, n) when the optimizer reports them."""
        assert self.prediction is not None and self.theta_1 is not None and self.theta_2 is not None
        assert self.u_1 is not None
        e = theta - self.prediction
        ete = torch.where(rows, (e * e).sum(-1), torch.full_like(e[:, 0], math.nan))
        skipped = torch.zeros(theta.shape[0], dtype=torch.long, device=theta.device)
        n = theta.shape[1]
        if self.adaptation is None or not self._params or not bool(rows.any()):
            return ete, skipped, None, None
        bad = rows & (~torch.isfinite(e).all(-1) | (e.abs().amax(-1) > self.max_error))
        if bool(bad.any()):
            log.warning("adaptation: identification error at sample %d is non-finite or above max_error=%g for "
                        "robot(s) %s; their update is skipped", self.k, self.max_error, _rows(bad))
            skipped = torch.where(bad, n, skipped)
        learn = rows & ~bad
        if not bool(learn.any()):
            return ete, skipped, None, None
        safe_e = torch.where(learn[:, None], e, torch.zeros_like(e))
        u_2 = self._u_prev(self.u_2, self.u_1)
        loss = self.model.one_step_loss(torch.where(learn[:, None], theta, self.prediction), self.theta_1,
                                        self.theta_2, self.u_1, u_2)
        if not torch.isfinite(loss):
            log.warning("adaptation: non-finite one-step loss at sample %d, update skipped", self.k)
            return ete, torch.where(learn, n, skipped), None, None
        backup = [p.detach().clone() for p in self._params]
        self.adaptation.zero_grad(set_to_none=True)
        loss.backward()
        opt = self.adaptation
        if isinstance(opt, UsesIdentificationError):
            opt.set_context(self._params[0], e=safe_e.reshape(self._params[0].shape[:-1]))
        opt.step()
        if isinstance(opt, UsesIdentificationError):
            law = opt.skipped(self._params[0])
            if law is not None:
                skipped = skipped + law.reshape(theta.shape[0], -1).sum(-1).to(skipped.dtype) * learn
        with torch.no_grad():
            for p, b in zip(self._params, backup, strict=True):
                keep = ~learn if p.shape[0] == theta.shape[0] else None  # per-instance rows
                finite = torch.isfinite(p).flatten(1).all(-1) if p.shape[0] == theta.shape[0] else None
                if keep is not None and finite is not None:
                    broken = learn & ~finite
                    if bool(broken.any()):
                        log.warning("adaptation: non-finite weights at sample %d for robot(s) %s; reverted",
                                    self.k, _rows(broken))
                        skipped = torch.where(broken, n, skipped)
                    restore = (keep | broken).view(-1, *([1] * (p.dim() - 1)))
                    p.copy_(torch.where(restore, b, p))
                elif not bool(torch.isfinite(p).all()):
                    p.copy_(b)
                    skipped = torch.where(learn, n, skipped)
        eps = bound = None
        if isinstance(opt, ReportsAPosterioriError):
            out = opt.a_posteriori(self._params[0])
            if out is not None and out[0].numel() == e.numel():
                eps, bound = (x.reshape(e.shape) for x in out)
                nan = torch.full_like(e, math.nan)
                eps, bound = torch.where(learn[:, None], eps, nan), torch.where(learn[:, None], bound, nan)
        return ete, skipped, eps, bound

    # ------------------------------------------------------------------ one sample
    def step(self, meas: Measurement, inject_solver_fault: bool | torch.Tensor = False) -> ControlStep:
        """Adapt, forecast, solve; returns the input (B, n) to apply over the next period.

        ``inject_solver_fault`` ((B,) bool or one for all) poisons those robots' NMPC problems with
        NaN (fault testing): the solver must fall back to their shifted previous plans."""
        events: list[tuple[int, str]] = []
        theta = meas.theta.to(self.dtype)
        batch = theta.shape[0]
        valid = torch.isfinite(theta).all(-1)
        if self.prediction is None:
            if not bool(valid.all()):
                raise ValueError(f"controller: the first joint measurement must be valid (robot(s) {_rows(~valid)})")
            self.rejections = torch.zeros(batch, dtype=torch.long, device=theta.device)
        assert self.rejections is not None
        if self.prediction is not None:
            theta = torch.where(valid[:, None], theta, self.prediction)  # finite everywhere from here
        # the gate first: a rejected measurement is neither learned from nor used by the NMPC
        if self.estimate is not None:
            jump = (theta - self.estimate).abs().amax(-1)
            reject = valid & (jump > self.measurement_gate) & (self.rejections < self.max_rejections)
            for b in _rows(reject):
                events.append((b, f"joint measurement rejected: jumped {float(jump[b]):.3g} rad in one sample "
                                  f"(gate {self.measurement_gate} rad)"))
            self.rejections = torch.where(reject, self.rejections + 1, torch.where(valid, 0, self.rejections))
            valid = valid & ~reject
        else:
            reject = torch.zeros_like(valid)
        t0 = time.perf_counter()
        have = self.theta_1 is not None and self.theta_2 is not None and self.u_1 is not None
        history_ok = self.ok_1 & self.ok_2 if have else torch.zeros_like(valid)  # type: ignore[operator]
        rows = valid & history_ok
        # transitions that would have been learned from but for a rejected measurement or a
        # clipped input: their update is skipped (and counted)
        refused = {"measurement rejected": reject & history_ok}
        if have:  # the inputs of the transition were applied as commanded
            assert self.u_ok_1 is not None
            u_ok = self.u_ok_1 & (self.u_ok_2 if self.model.uses_previous_input and self.u_ok_2 is not None
                                  else torch.ones_like(self.u_ok_1))
            refused["input clipped by the plant"] = rows & ~u_ok
            rows = rows & u_ok
        transition = None
        y = y_ok = None
        est = self.disturbance
        if have:
            assert self.theta_1 is not None and self.theta_2 is not None and self.u_1 is not None
            u_2 = self.u_2 if self.u_2 is not None else torch.zeros_like(self.u_1)
            transition = Transition(theta, self.theta_1, self.theta_2, self.u_1, u_2, rows)
            if est.weights == "prior":
                y, y_ok = est.raw(transition)
        if self.prediction is not None and have:
            ete, skipped, eps, bound = self._adapt(theta, rows)
        else:
            ete = torch.full((batch,), math.nan, dtype=self.dtype, device=theta.device)
            skipped = torch.zeros(batch, dtype=torch.long, device=theta.device)
            eps = bound = None
        for b in _rows(skipped > 0):
            self.adapt_skipped_total += int(skipped[b])
            events.append((b, f"adaptation skipped {int(skipped[b])} rows (non-finite or huge error)"))
        if self.adaptation is not None and self._params:
            n = theta.shape[1]
            for why, mask in refused.items():
                for b in _rows(mask):
                    skipped[b] = n
                    self.adapt_skipped_total += n
                    events.append((b, f"adaptation skipped {n} rows ({why})"))
        adapt_time = time.perf_counter() - t0
        held = ~valid
        if bool(held.any()):
            assert self.prediction is not None
            theta = torch.where(held[:, None], self.prediction.detach(), theta)
            self.measurement_holds += int(held.sum())
            for b in _rows(held & ~reject):
                events.append((b, "joint measurement missing: holding the model's estimate"))
        if transition is not None and est.weights == "posterior":
            y, y_ok = est.raw(transition)
        usable = valid & (skipped == 0)
        est.update(y, usable & y_ok if y_ok is not None else usable)
        self.theta_2, self.ok_2 = self.theta_1, self.ok_1
        self.theta_1, self.ok_1 = theta, valid
        theta_prev = self.estimate if self.estimate is not None else theta
        self.estimate = theta

        t0 = time.perf_counter()
        forecast = None
        if self.forecaster is not None and meas.objects is not None:
            self.forecaster.update(meas.objects.to(torch.float64))
            forecast = self.forecaster.forecast(self.horizon).to(self.dtype)
        forecast_time = time.perf_counter() - t0
        desired, spheres = self.task.desired_and_spheres(meas.t, self.horizon, batch, forecast, self.dtype)
        poison = torch.as_tensor(inject_solver_fault, device=theta.device).expand(batch)
        if bool(poison.any()):
            desired = torch.where(poison[:, None, None], torch.full_like(desired, math.nan), desired)
            for b in _rows(poison):
                events.append((b, "solver fault injected (NaN problem)"))
        u_prev = self._u_prev(self.u_1, theta)
        result = self.solver.solve(self.task.problem(theta, theta_prev, u_prev, desired, spheres), self.plan)
        for b in _rows(result.fallback):
            events.append((b, "solver failed: applying the shifted previous plan"))
        self.plan = result.plan.detach()
        u = result.u.detach()
        with torch.no_grad():
            self.prediction = self.model.step(theta, theta_prev, u, u_prev)
        self.u_2, self.u_1 = self.u_1, u
        self.u_ok_2 = self.u_ok_1
        self.u_ok_1 = torch.isfinite(u).all(-1) & (u.abs() <= self.solver.u_max.to(u)).all(-1)
        self.k += 1
        return ControlStep(u, result, desired, forecast, theta, held, self.prediction, ete, skipped, eps, bound,
                           adapt_time, forecast_time, events)


def _rows(mask: torch.Tensor) -> list[int]:
    """The indices where ``mask`` (B,) is true."""
    return [int(i) for i in torch.nonzero(mask).flatten()]
