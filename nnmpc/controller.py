"""The adaptive neuro-predictive controller: everything on the controller side of the loop.

At each sample k it receives a :class:`Measurement` (joint angles and object positions, nothing
else), and in order (SPEC §1, §6–§8):

1. adapts the joint predictor's output layers on the new measurement (Lyapunov law or a
   baseline optimizer, in a plain ``loss.backward(); opt.step()`` loop);
2. updates the moving-object forecasters and forecasts N_P samples ahead;
3. builds the NMPC problem (desired points over the horizon, forecast obstacles, static boxes)
   and solves it, warm-started from its previous plan;
4. returns the first voltage.

It is built from the arm's *kinematics* (geometry is known to the controller), a prediction
model, and the task (reference path, obstacle shapes); it holds no reference to the plant or to
the robot's dynamic parameters. B independent robots are controlled at once (batch rows).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from nnmpc.adaptation.lyapunov import LyapunovOptimizer
from nnmpc.mpc.objective import MPCObjective, SolveResult
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.predictors.moving_object import ObjectPredictor
from nnmpc.robot.kinematics import SerialChainKinematics

log = logging.getLogger(__name__)

FAR_AWAY = 1.0e3  # m: where an object that has not been seen yet is assumed to be
DISTURBANCES = ("none", "residual", "input")  # controller.disturbance (offset-free MPC)
DISTURBANCE_WEIGHTS = ("prior", "posterior")  # controller.disturbance_weights: w(k−1) or the adapted w(k)


def noise_adaptive_gain(window: torch.Tensor, scale: float) -> torch.Tensor:
    """K = q² / (q² + s²) (B, n) from raw disturbance estimates ``window`` (m >= 2, B, n), oldest
    first, and ``scale`` q: s = 1.4826 median_k |y(k) − y(k−1)| / √2 is a robust per-joint
    standard deviation of white noise on y (a step moves one difference, not the median)."""
    s = (1.4826 / math.sqrt(2.0)) * (window[1:] - window[:-1]).abs().median(dim=0).values
    q2 = float(scale) ** 2
    return q2 / (q2 + s * s)


@dataclass
class Measurement:
    """What the sensors report at sample k.

    t: time, s. theta: joint angles (B, n) rad (NaN: not measured this sample).
    objects: positions of the forecast objects (B, n_obj, 3) m (NaN rows: not measured), or None.
    """

    t: float
    theta: torch.Tensor
    objects: torch.Tensor | None = None


@dataclass
class ControlStep:
    """The controller's output and diagnostics for one sample (batch rows = robots)."""

    voltage: torch.Tensor
    solve: SolveResult
    desired: torch.Tensor
    object_forecast: torch.Tensor | None
    theta_estimate: torch.Tensor
    measurement_held: bool
    prediction_next: torch.Tensor
    ete: float = float("nan")
    adapt_skipped: int = 0
    adapt_time: float = 0.0
    forecast_time: float = 0.0
    events: list[str] = field(default_factory=list)
    #: |ε| (B, n) of this sample's Lyapunov update and Theorem 1's bound λ|e| on it (target units,
    #: rad); NaN where no Lyapunov update was made (other adaptations, skipped or too early).
    a_posteriori_error: torch.Tensor = field(default_factory=lambda: torch.empty(0, 0))
    error_bound: torch.Tensor = field(default_factory=lambda: torch.empty(0, 0))

    @property
    def v_star(self) -> float:
        """V*(k) of [18]/[26]: the optimal cost plus F = EᵀE (summed over robots)."""
        ete = 0.0 if math.isnan(self.ete) else self.ete
        return float(self.solve.cost.sum()) + ete


class NeuroPredictiveController:
    """Adaptive NMPC for B robots.

    Args:
        kinematics: the arm's kinematics (link capsules, EE).
        model: joint prediction model (a :class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor`
            with B instances, or any :class:`JointPredictionModel`).
        objective: the NMPC objective over ``model`` (N_P, N_C, cost).
        solver: a solver with ``solve(problem, previous_plan) -> SolveResult``.
        adaptation: optimizer over the model's output layers, or None (no adaptation).
        object_predictor: forecaster of the measured moving objects, or None.
        reference: t (s) array (H,) → desired EE points (H, 3) m, or None when the reference is the
            forecast of object ``target_index`` (a moving target).
        target_index: which forecast object is the target (S3), or None.
        box_centers, box_half_extents: static boxes (K, 3) m.
        sphere_radii: radii (S,) m of the forecast objects that are obstacles (all but the target).
        sample_time: T, s. v_max: V. batch_size: B.
        max_error: an identification error |e| above this (rad), or a non-finite one, is not
            learned from: that sample's adaptation update is skipped and counted.
        measurement_gate: a measured angle that jumped more than this (rad) since the last estimate
            (more than the motors can move in one sample) is treated as missing (the estimate is
            held) for the NMPC; at most ``max_rejections`` samples in a row.
        disturbance: offset-free MPC, a disturbance estimate d(k) refreshed at every sample from
            the last measured transition θ(k−1) → θ(k) and held over the horizon by the model
            (it enters every fed-back one-step prediction, and the prediction x̂(k+1) the next
            adaptation compares with). ``"none"``: the paper, no estimate. ``"input"``: a voltage
            offset (B, n) V added to V(k) and V(k−1), the V that makes the model reproduce θ(k)
            (a load torque enters the motor equation exactly as a voltage does, SPEC §3).
            ``"residual"``: an output offset in target units (angle or increment),
            x(k) − w φ(k−1). Either is zero while the sample's adaptation was skipped or its
            measurement was missing or rejected. Needs a model with ``supports_output_offset``
            (the learned joint MLPs); others ignore it, with a warning.
        disturbance_weights: which output weights the estimate is computed with: ``"prior"``,
            w(k−1), those in force when x̂(k) was predicted (d(k) then explains the whole
            identification error, and the adapted model carries it on top of its own
            correction), or ``"posterior"``, the adapted w(k) (the corrected model then
            reproduces θ(k) exactly).
        disturbance_filter: β in [0, 1): d(k) = β d(k−1) + (1 − β) estimate(k) (0: the raw one).
        disturbance_noise_scale: q (V for ``"input"``, target units for ``"residual"``) > 0, or
            None (off: the raw estimate). Noise-adaptive gain: per joint, the last
            ``disturbance_window`` raw estimates y give a robust noise level
            s = 1.4826 median|y(k) − y(k−1)| / √2 (a single step, such as a load change, moves
            one difference and not the median), and d(k) = d(k−1) + K (y(k) − d(k−1)) with
            K = q² / (q² + s²): ≈ 1 while the estimate is clean, ≪ 1 when measurement noise
            dominates. The filter starts at zero and holds it until 4 raw estimates (3
            differences) give a noise level; s then uses the (partial) window. β filters the result.
        disturbance_window: W >= 3 raw estimates in the noise level (a transient of fewer than
            W/2 samples does not move it).
    """

    def __init__(self, kinematics: SerialChainKinematics, model: JointPredictionModel, objective: MPCObjective,
                 solver, adaptation: torch.optim.Optimizer | None, object_predictor: ObjectPredictor | None,
                 reference: Callable[[np.ndarray], np.ndarray] | None, target_index: int | None,
                 box_centers: np.ndarray, box_half_extents: np.ndarray, sphere_radii: np.ndarray,
                 sample_time: float, v_max: float, batch_size: int = 1, dtype: torch.dtype = torch.float64,
                 max_error: float = 1.0, measurement_gate: float = 2.0, max_rejections: int = 2,
                 disturbance: str = "none", disturbance_weights: str = "prior", disturbance_filter: float = 0.0,
                 disturbance_noise_scale: float | None = None, disturbance_window: int = 16):
        if reference is None and target_index is None:
            raise ValueError("controller: needs a reference path or a target to forecast")
        if disturbance not in DISTURBANCES:
            raise ValueError(f"controller.disturbance={disturbance!r} is invalid: allowed one of {list(DISTURBANCES)}")
        if not 0.0 <= float(disturbance_filter) < 1.0:
            raise ValueError(f"controller.disturbance_filter={disturbance_filter!r} is invalid: allowed [0, 1)")
        if disturbance_noise_scale is not None and not (math.isfinite(float(disturbance_noise_scale))
                                                        and float(disturbance_noise_scale) > 0.0):
            raise ValueError(f"controller.disturbance_noise_scale={disturbance_noise_scale!r} is invalid: "
                             "allowed > 0 (or null: off)")
        if int(disturbance_window) < 3:
            raise ValueError(f"controller.disturbance_window={disturbance_window!r} is invalid: allowed >= 3")
        if disturbance != "none" and not getattr(model, "supports_output_offset", False):
            log.warning("controller.disturbance=%s: the %s model takes no output offset; ignored (none)",
                        disturbance, type(model).__name__)
            disturbance = "none"
        if disturbance_weights not in DISTURBANCE_WEIGHTS:
            raise ValueError(f"controller.disturbance_weights={disturbance_weights!r} is invalid: allowed one of "
                             f"{list(DISTURBANCE_WEIGHTS)}")
        self.disturbance = disturbance
        self.disturbance_weights = disturbance_weights
        self.disturbance_filter = float(disturbance_filter)
        self.disturbance_noise_scale = None if disturbance_noise_scale is None else float(disturbance_noise_scale)
        self.disturbance_window = int(disturbance_window)
        self.kinematics = kinematics
        self.model = model
        self.objective = objective
        self.solver = solver
        self.adaptation = adaptation
        self.object_predictor = object_predictor
        self.reference = reference
        self.target_index = target_index
        self.sample_time = float(sample_time)
        self.v_max = float(v_max)
        self.batch_size = int(batch_size)
        self.dtype = dtype
        self.max_error = float(max_error)
        self.measurement_gate = float(measurement_gate)
        self.max_rejections = int(max_rejections)
        self._rejections = 0
        self.box_centers = torch.as_tensor(box_centers, dtype=dtype)[None] if len(box_centers) else None
        self.box_half = torch.as_tensor(box_half_extents, dtype=dtype) if len(box_half_extents) else None
        self.sphere_radii = torch.as_tensor(sphere_radii, dtype=dtype) if len(sphere_radii) else None
        self.horizon = objective.horizon
        self._params = [p for p in getattr(model, "output_parameters", lambda: [])()]
        self.reset()

    def reset(self) -> None:
        """Forget the history (not the model's weights)."""
        self.k = 0
        # the last two measured angles, newest first: θ(k−1), θ(k−2) while sample k is handled
        self.theta_hist: list[torch.Tensor | None] = [None, None]
        self.estimate: torch.Tensor | None = None
        self.estimate_prev: torch.Tensor | None = None
        self.last_voltage: torch.Tensor | None = None
        self.voltage_before_last: torch.Tensor | None = None
        self.prediction: torch.Tensor | None = None
        self.plan: torch.Tensor | None = None
        self.adapt_skipped_total = 0
        self.measurement_holds = 0
        self.offset: torch.Tensor | None = None  # d(k) (B, n), target units; None: no correction
        self._offset_state: torch.Tensor | None = None  # filtered estimate, held over unusable samples
        self._raw_window: torch.Tensor | None = None  # (≤ W, B, n) the last raw estimates, oldest first
        self.offset_gain: torch.Tensor | None = None  # K (B, n) of the last update (noise-adaptive gain)
        self._set_offset(None)
        if self.object_predictor is not None:
            self.object_predictor.reset()

    def _vprev(self, v: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """``voltage_prev`` keyword for models that take V(k−1) (zeros before the first sample)."""
        if not getattr(self.model, "uses_voltage_prev", False):
            return {}
        return {"voltage_prev": v if v is not None else torch.zeros(self.batch_size, self.kinematics.n_joints,
                                                                     dtype=self.dtype)}

    # ------------------------------------------------------------------ disturbance estimate
    def _set_offset(self, d: torch.Tensor | None) -> None:
        self.offset = d
        if self.disturbance == "residual":
            self.model.output_offset = d  # type: ignore[attr-defined]
        elif self.disturbance == "input":
            self.model.input_offset = d  # type: ignore[attr-defined]

    def _estimate_offset(self, theta: torch.Tensor) -> torch.Tensor | None:
        """The raw disturbance estimate at the last transition θ(k−1) → θ(k) with the weights in
        force now (None: no transition yet): the output residual x(k) − w φ(k−1), or the voltage
        offset that reproduces θ(k)."""
        th1, th2, v1 = self.theta_hist[0], self.theta_hist[1], self.last_voltage
        if self.disturbance == "none" or th1 is None or th2 is None or v1 is None:
            return None
        v2 = self.voltage_before_last if self.voltage_before_last is not None else torch.zeros_like(v1)
        model = self.model
        with torch.no_grad():
            if self.disturbance == "residual":
                d = model.target_of(theta, th1) - model.output(th1, th2, v1, **self._vprev(v2))  # type: ignore
            else:
                d = model.input_offset_for(theta, th1, th2, v1, self._vprev(v2).get("voltage_prev"),  # type: ignore
                                           start=self.offset, bound=self.v_max)
        return d if bool(torch.isfinite(d).all()) else None

    def _update_offset(self, estimate: torch.Tensor | None, usable: bool) -> None:
        """d(k) from the raw ``estimate`` y(k) when ``usable`` (the measurement was valid and not
        rejected, and its adaptation update was not skipped): the noise-adaptive blend
        d(k−1) + K (y(k) − d(k−1)) (``disturbance_noise_scale``), then β d(k−1) + (1 − β) ·.
        Otherwise the applied offset is zero for that sample, so a fault injects nothing, and the
        filter's state and noise window are held (nothing from the faulty sample enters them)."""
        if self.disturbance == "none":
            return
        if not usable or estimate is None:
            self._set_offset(torch.zeros_like(self.offset) if self.offset is not None else None)
            return
        prev = self._offset_state
        if self.disturbance_noise_scale is not None:
            w = estimate[None] if self._raw_window is None else torch.cat([self._raw_window, estimate[None]])
            self._raw_window = w[-self.disturbance_window:]
            if prev is None:
                prev = torch.zeros_like(estimate)  # the filter starts at no correction
            if self._raw_window.shape[0] < min(4, self.disturbance_window):
                gain = torch.zeros_like(estimate)  # no noise level yet (< 3 differences): hold zero
            else:
                gain = noise_adaptive_gain(self._raw_window, self.disturbance_noise_scale)
            estimate = prev + gain * (estimate - prev)
            self.offset_gain = gain
        beta = self.disturbance_filter
        if beta > 0.0 and prev is not None:
            estimate = beta * prev + (1.0 - beta) * estimate
        self._offset_state = estimate
        self._set_offset(estimate)

    # ------------------------------------------------------------------ adaptation
    def _adapt(self, theta: torch.Tensor) -> tuple[float, int]:
        """One adaptation step on θ(k) with the inputs of sample k−1; returns (EᵀE, skipped rows)."""
        th1, th2, v1 = self.theta_hist[0], self.theta_hist[1], self.last_voltage
        if self.prediction is None or th1 is None or th2 is None or v1 is None:
            return float("nan"), 0
        v2 = self.voltage_before_last if self.voltage_before_last is not None else torch.zeros_like(v1)
        e = theta - self.prediction
        ete = float((e * e).sum())
        if self.adaptation is None or not self._params:
            return ete, 0
        if not bool(torch.isfinite(e).all()) or float(e.abs().max()) > self.max_error:
            log.warning("adaptation: identification error %.3g rad at sample %d is non-finite or above "
                        "max_error=%g; update skipped", float(e.abs().max()), self.k, self.max_error)
            return ete, int(e.numel())
        loss = self.model.one_step_loss(theta, th1, th2, v1, **self._vprev(v2))  # type: ignore[attr-defined]
        if not torch.isfinite(loss):
            log.warning("adaptation: non-finite one-step loss at sample %d, update skipped", self.k)
            return ete, int(e.numel())
        backup = [p.detach().clone() for p in self._params]
        self.adaptation.zero_grad(set_to_none=True)
        loss.backward()
        if isinstance(self.adaptation, LyapunovOptimizer):
            self.adaptation.set_context(self._params[0], e=e.reshape(self._params[0].shape[:-1]))
        self.adaptation.step()
        skipped = int(self.adaptation.last_info.get("n_skipped", 0)) if isinstance(
            self.adaptation, LyapunovOptimizer) else 0
        if isinstance(self.adaptation, LyapunovOptimizer):
            state, lam = self.adaptation.state[self._params[0]], self.adaptation.param_groups[0]["lam"]
            self._eps_bound = (state["last_eps"].abs().reshape(e.shape),
                               (torch.as_tensor(lam, dtype=e.dtype) * state["last_e"].abs()).reshape(e.shape))
        with torch.no_grad():
            if not all(bool(torch.isfinite(p).all()) for p in self._params):
                for p, b in zip(self._params, backup, strict=True):
                    p.copy_(b)
                log.warning("adaptation: update gave non-finite weights at sample %d; reverted", self.k)
                skipped = int(e.numel())
                self._eps_bound = (torch.full_like(e, math.nan), torch.full_like(e, math.nan))
        return ete, skipped

    # ------------------------------------------------------------------ one sample
    def step(self, meas: Measurement, inject_solver_fault: bool = False) -> ControlStep:
        """Adapt, forecast, solve; returns the voltage (B, n) to apply over the next period.

        ``inject_solver_fault`` poisons this sample's NMPC problem with NaN (fault testing): the
        solver must fall back to its shifted previous plan."""
        events: list[str] = []
        theta = meas.theta.to(self.dtype)
        valid = bool(torch.isfinite(theta).all())
        if not valid and self.prediction is None:
            raise ValueError("controller: the first joint measurement must be valid")
        t0 = time.perf_counter()
        self._eps_bound = (torch.full_like(theta, math.nan), torch.full_like(theta, math.nan))
        prior = self._estimate_offset(theta) if valid and self.disturbance_weights == "prior" else None
        ete, skipped = (self._adapt(theta) if valid else (float("nan"), 0))
        if skipped:
            self.adapt_skipped_total += skipped
            events.append(f"adaptation skipped {skipped} rows (non-finite or huge error)")
        adapt_time = time.perf_counter() - t0
        jump = 0.0 if self.estimate is None or not valid else float((theta - self.estimate).abs().max())
        if jump > self.measurement_gate and self._rejections < self.max_rejections:
            valid = False
            self._rejections += 1
            events.append(f"joint measurement rejected: jumped {jump:.3g} rad in one sample "
                          f"(gate {self.measurement_gate} rad)")
        elif valid:
            self._rejections = 0
        held = not valid
        if held:
            assert self.prediction is not None
            theta = self.prediction.detach().clone()
            self.measurement_holds += 1
            if not events or "rejected" not in events[-1]:
                events.append("joint measurement missing: holding the model's estimate")
        if valid and not skipped:
            self._update_offset(prior if self.disturbance_weights == "prior" else self._estimate_offset(theta), True)
        else:
            self._update_offset(None, False)
        self.theta_hist = [theta if valid else None, self.theta_hist[0]]
        theta_prev = self.estimate if self.estimate is not None else theta
        self.estimate_prev, self.estimate = self.estimate, theta

        t0 = time.perf_counter()
        forecast = None
        if self.object_predictor is not None and meas.objects is not None:
            self.object_predictor.update(meas.objects.to(torch.float64))
            forecast = self.object_predictor.forecast(self.horizon).to(self.dtype)
            forecast = torch.nan_to_num(forecast, nan=FAR_AWAY)
        forecast_time = time.perf_counter() - t0

        spheres: torch.Tensor | None
        if self.target_index is not None:
            assert forecast is not None, "a moving target needs object measurements"
            desired = forecast[:, :, self.target_index]
            spheres = torch.cat([forecast[:, :, : self.target_index], forecast[:, :, self.target_index + 1:]], 2)
        else:
            assert self.reference is not None
            times = meas.t + self.sample_time * np.arange(1, self.horizon + 1)
            desired = torch.as_tensor(self.reference(times), dtype=self.dtype)[None].expand(self.batch_size, -1, -1)
            spheres = forecast
        if spheres is not None and spheres.shape[2] == 0:
            spheres = None
        if inject_solver_fault:
            desired = torch.full_like(desired, float("nan"))
            events.append("solver fault injected (NaN problem)")
        vprev = self._vprev(self.last_voltage)
        problem = MPCProblem(theta, theta_prev, desired,
                             Obstacles(spheres, self.sphere_radii if spheres is not None else None,
                                       self.box_centers, self.box_half), vprev.get("voltage_prev"))
        result = self.solver.solve(problem, self.plan)
        if bool(result.fallback.any()):
            events.append("solver failed: applying the shifted previous plan")
        self.plan = result.plan.detach()
        voltage = result.voltage.detach()
        with torch.no_grad():
            self.prediction = self.model.step(theta, theta_prev, voltage, **vprev)
        self.voltage_before_last, self.last_voltage = self.last_voltage, voltage
        self.k += 1
        return ControlStep(voltage, result, desired, forecast, theta, held, self.prediction, ete, skipped,
                           adapt_time, forecast_time, events, *self._eps_bound)
