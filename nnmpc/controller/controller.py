"""The adaptive NMPC controller of B robots (docs/model.md#overview, #disturbance, #adaptation,
#object-predictors, #nmpc).

At each sample k it receives a :class:`~nnmpc.controller.types.Measurement` (joint angles and
object positions, nothing else) and :meth:`NeuroPredictiveController.step` runs, in order:

1. **gate**: which measurements are valid (measured, not a jump beyond the measurement gate) and
   which robots' last transition may be learned from;
2. **estimate**: the disturbance estimate's raw value with the weights in force (``prior``);
3. **adapt**: one adaptation step of the output layers (:mod:`nnmpc.controller.adapt`); then
   a held robot's measurement is replaced by the model's estimate, and the disturbance filter is
   updated (``posterior`` weights: the raw estimate from the adapted ones);
4. the **guard** (:mod:`nnmpc.controller.guard`) sees the errors and the state;
5. **forecast** the moving objects N_P samples ahead;
6. **solve** the NMPC problem (:class:`~nnmpc.mpc.task.ControlTask`), warm-started from the
   previous plan, with the disturbance offsets in the problem; predict x̂(k+1) and return u(k).

It is built from a solver (whose objective holds the model, the arm's kinematics and the cost)
and the task; it holds no reference to the plant or to the robot's dynamic parameters. What it
remembers between samples is :attr:`NeuroPredictiveController.state`
(:class:`~nnmpc.controller.state.ControllerState`). Every decision is per robot: one robot's
missing or rejected measurement, skipped adaptation row, unusable disturbance estimate or solver
fallback never changes what another robot does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from nnmpc.controller.adapt import Adaptation, adapt_output_layers, rows_of
from nnmpc.controller.guard import GuardContext, StepGuard
from nnmpc.controller.state import ControllerState
from nnmpc.controller.types import ControlStep, Measurement
from nnmpc.estimation.disturbance import DisturbanceEstimator, NoDisturbance, Transition
from nnmpc.mpc.objective import SolveResult
from nnmpc.mpc.solvers.base import Solver
from nnmpc.mpc.task import ControlTask
from nnmpc.predictors.base import offset_kwargs
from nnmpc.predictors.moving_object import ObjectPredictor

__all__ = ["NeuroPredictiveController"]


@dataclass
class _Gate:
    """The gate's verdict on sample k (B rows): θ(k) (B, n) (a missing row replaced by the last
    prediction), valid (B,), rejected (B,), the rows whose transition may be learned from, the
    transitions refused and why (B,) masks, and the transition itself (or None)."""

    theta: torch.Tensor
    valid: torch.Tensor
    reject: torch.Tensor
    rows: torch.Tensor
    refused: dict[str, torch.Tensor]
    transition: Transition | None
    events: list[tuple[int, str]] = field(default_factory=list)
    frozen: torch.Tensor | None = None  # (B,) rows refused only because the guard froze them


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
        guard: the :class:`~nnmpc.controller.guard.StepGuard` between adaptation and the solve
            (default: one that changes nothing).

    Adaptation (and the disturbance estimate) learn only from transitions whose three
    measurements θ(k−2), θ(k−1), θ(k) were all valid (not missing, not rejected by the gate,
    not held) and whose inputs were applied as commanded (finite and within ±u_max, so the
    plant did not clip them).
    """

    def __init__(self, solver: Solver, task: ControlTask, adaptation: torch.optim.Optimizer | None = None,
                 forecaster: ObjectPredictor | None = None, disturbance: DisturbanceEstimator | None = None,
                 max_error: float = 1.0, measurement_gate: float = 2.0, max_rejections: int = 2,
                 guard: StepGuard | None = None):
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
        self.guard = guard if guard is not None else StepGuard()
        self._params = list(self.model.adaptable_parameters())
        self.disturbance = (disturbance or NoDisturbance()).attach(self.model, solver.u_max)
        self.sample_time = float(task.sample_time)
        self.horizon = self.objective.horizon
        self.dtype = solver.dtype
        self.max_error = float(max_error)
        self.measurement_gate = float(measurement_gate)
        self.max_rejections = int(max_rejections)
        self.state = ControllerState()
        self.reset()

    def reset(self) -> None:
        """Forget the history (not the model's weights)."""
        self.state = ControllerState()
        self.guard.reset()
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

    # ------------------------------------------------------------------ the stages of a sample
    def _gate(self, meas: Measurement) -> _Gate:
        """Validity of θ(k) (missing rows, jumps beyond the gate) and which robots' transition
        θ(k−2), θ(k−1) → θ(k) may be learned from."""
        s = self.state
        events: list[tuple[int, str]] = []
        theta = meas.theta.to(self.dtype)
        valid = torch.isfinite(theta).all(-1)
        if s.prediction is None:
            if not bool(valid.all()):
                raise ValueError(f"controller: the first joint measurement must be valid (robot(s) {rows_of(~valid)})")
            s.rejections = torch.zeros(theta.shape[0], dtype=torch.long, device=theta.device)
        assert s.rejections is not None
        if s.prediction is not None:
            theta = torch.where(valid[:, None], theta, s.prediction)  # finite everywhere from here
        reject = torch.zeros_like(valid)
        if s.estimate is not None:  # a rejected measurement is neither learned from nor used by the NMPC
            jump = (theta - s.estimate).abs().amax(-1)
            reject = valid & (jump > self.measurement_gate) & (s.rejections < self.max_rejections)
            for b in rows_of(reject):
                events.append((b, f"joint measurement rejected: jumped {float(jump[b]):.3g} rad in one sample "
                                  f"(gate {self.measurement_gate} rad)"))
            s.rejections = torch.where(reject, s.rejections + 1, torch.where(valid, 0, s.rejections))
            valid = valid & ~reject
        have = s.has_transition
        history_ok = s.ok_1 & s.ok_2 if have else torch.zeros_like(valid)  # type: ignore[operator]
        rows = valid & history_ok
        # transitions that would have been learned from but for a rejected measurement, a
        # clipped input or the guard: their update is skipped (and counted)
        refused = {"measurement rejected": reject & history_ok}
        transition = None
        if have:
            assert s.u_ok_1 is not None and s.theta_1 is not None and s.theta_2 is not None and s.u_1 is not None
            u_ok = s.u_ok_1 & (s.u_ok_2 if self.model.uses_previous_input and s.u_ok_2 is not None
                               else torch.ones_like(s.u_ok_1))
            refused["input clipped by the plant"] = rows & ~u_ok
            rows = rows & u_ok
            frozen = rows & s.frozen if s.frozen is not None else torch.zeros_like(rows)
            refused["frozen by the guard"] = frozen
            u_2 = s.u_2 if s.u_2 is not None else torch.zeros_like(s.u_1)
            # a frozen robot's transition is sound: its error is still measured (the guard
            # watches it) and the disturbance estimate still follows it
            transition = Transition(theta, s.theta_1, s.theta_2, s.u_1, u_2, rows)
            return _Gate(theta, valid, reject, rows & ~frozen, refused, transition, events, frozen)
        return _Gate(theta, valid, reject, rows, refused, transition, events)

    def _adapt(self, g: _Gate) -> Adaptation:
        """One adaptation step on the gate's rows; the refused transitions counted as skipped."""
        s, theta = self.state, g.theta
        t0 = time.perf_counter()
        if s.prediction is not None and g.transition is not None:
            a = adapt_output_layers(self.model, self.adaptation, self._params, s, theta, g.rows, self.max_error)
        else:
            nan = torch.full((theta.shape[0],), math.nan, dtype=self.dtype, device=theta.device)
            a = Adaptation(nan, torch.full_like(theta, math.nan),
                           torch.zeros(theta.shape[0], dtype=torch.long, device=theta.device))
        for b in rows_of(a.skipped > 0):
            s.adapt_skipped_total += int(a.skipped[b])
            g.events.append((b, f"adaptation skipped {int(a.skipped[b])} rows (non-finite or huge error)"))
        if self.adaptation is not None and self._params:
            n = theta.shape[1]
            for why, mask in g.refused.items():
                for b in rows_of(mask):
                    a.skipped[b] = n
                    s.adapt_skipped_total += n
                    g.events.append((b, f"adaptation skipped {n} rows ({why})"))
        if g.frozen is not None and bool(g.frozen.any()) and s.prediction is not None:
            e = theta - s.prediction
            a.error = torch.where(g.frozen[:, None], e, a.error)
            a.ete = torch.where(g.frozen, (e * e).sum(-1), a.ete)
        a.time = time.perf_counter() - t0
        return a

    def _estimate(self, g: _Gate, a: Adaptation) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Hold the model's estimate for the robots whose measurement is not valid, update the
        disturbance filter, remember θ(k). Returns θ(k), θ(k−1) for the NMPC and held (B,)."""
        s, theta = self.state, g.theta
        held = ~g.valid
        if bool(held.any()):
            assert s.prediction is not None
            theta = torch.where(held[:, None], s.prediction.detach(), theta)
            s.measurement_holds += int(held.sum())
            for b in rows_of(held & ~g.reject):
                g.events.append((b, "joint measurement missing: holding the model's estimate"))
        learned = a.skipped == 0
        if g.frozen is not None:
            learned = learned | g.frozen
        self.disturbance.adapted(g.transition, g.valid & learned)
        return theta, s.remember_measurement(theta, g.valid), held

    def _forecast(self, meas: Measurement) -> tuple[torch.Tensor | None, float]:
        """The objects' forecast (B, N_P, n_obj, 3) m or None, and its time (s)."""
        t0 = time.perf_counter()
        forecast = None
        if self.forecaster is not None and meas.objects is not None:
            self.forecaster.update(meas.objects.to(torch.float64))
            forecast = self.forecaster.forecast(self.horizon).to(self.dtype)
        return forecast, time.perf_counter() - t0

    def _solve(self, meas: Measurement, theta: torch.Tensor, theta_prev: torch.Tensor,
               forecast: torch.Tensor | None, inject_solver_fault: bool | torch.Tensor, ctx: GuardContext
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, SolveResult]:
        """The NMPC problem of this sample (poisoned with NaN where a fault is injected), solved
        from the last plan; the guard's limit; x̂(k+1) predicted. Returns u(k), desired, x̂(k+1)
        and the solver's result."""
        s, batch = self.state, theta.shape[0]
        desired, spheres = self.task.desired_and_spheres(meas.t, self.horizon, batch, forecast, self.dtype)
        poison = torch.as_tensor(inject_solver_fault, device=theta.device).expand(batch)
        if bool(poison.any()):
            desired = torch.where(poison[:, None, None], torch.full_like(desired, math.nan), desired)
            for b in rows_of(poison):
                ctx.events.append((b, "solver fault injected (NaN problem)"))
        u_prev = self._u_prev(s.u_1, theta)
        d, v = self.disturbance.offsets()
        problem = self.task.problem(theta, theta_prev, u_prev, desired, spheres, output_offset=d, input_offset=v)
        result = self.guard.limit(ctx, self.solver.solve(problem, s.plan))
        for b in rows_of(result.fallback):
            ctx.events.append((b, "solver failed: applying the shifted previous plan"))
        s.plan = result.plan.detach()
        u = result.u.detach()
        with torch.no_grad():
            s.prediction = self.model.step(theta, theta_prev, u, u_prev, **offset_kwargs(d, v))
        s.remember_input(u, self.solver.u_max)
        return u, desired, s.prediction, result

    # ------------------------------------------------------------------ one sample
    def step(self, meas: Measurement, inject_solver_fault: bool | torch.Tensor = False) -> ControlStep:
        """Gate → estimate → adapt → forecast → solve; returns the input (B, n) to apply over the
        next period, with the sample's diagnostics.

        ``inject_solver_fault`` ((B,) bool or one for all) poisons those robots' NMPC problems with
        NaN (fault testing): the solver must fall back to their shifted previous plans."""
        g = self._gate(meas)
        self.disturbance.observe(g.transition)
        a = self._adapt(g)
        theta, theta_prev, held = self._estimate(g, a)
        ctx = GuardContext(self.state.k, theta, a.error, held, self.state, g.events, self.solver.u_max)
        self.guard.check(ctx)
        forecast, forecast_time = self._forecast(meas)
        u, desired, prediction, result = self._solve(meas, theta, theta_prev, forecast, inject_solver_fault, ctx)
        self.state.k += 1
        d, v = self.disturbance.offsets()
        return ControlStep(u, result, desired, forecast, theta, held, prediction, a.ete, a.skipped,
                           a.eps, a.bound, a.time, forecast_time, ctx.events, d, v)
