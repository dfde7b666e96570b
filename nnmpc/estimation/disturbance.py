"""Offset-free MPC: a disturbance estimate d(k) held over the horizon of the NMPC problem.

Each sample the estimator looks at the last measured transition θ(k−1) → θ(k) and computes a raw
estimate y(k) (B, n) of what the model misses; the NMPC problem
(:class:`~nnmpc.mpc.rollout.MPCProblem`) then carries the filtered d(k) (:meth:`DisturbanceEstimator.
offsets`) into every fed-back one-step prediction of the model
(:class:`~nnmpc.predictors.base.OffsetModel`), and so does the prediction x̂(k+1) the next
adaptation compares with; the model holds no offset. One class
per disturbance model (``conf/disturbance/<name>.yaml``):

- :class:`NoDisturbance` (``none``): the paper, no estimate.
- :class:`InputDisturbance` (``input``): an input offset (V for the paper's motors) added to u(k)
  and u(k−1), the one that makes the model reproduce θ(k) (a load torque enters the motor
  equation exactly as a voltage does, docs/model.md#eq-12).
- :class:`OutputResidual` (``residual``): an output offset in target units (angle or increment),
  x(k) − w φ(k−1).

``weights``: which output weights the estimate is computed with: ``"prior"``, w(k−1), those in
force when x̂(k) was predicted (d(k) then explains the whole identification error, and the
adapted model carries it on top of its own correction), or ``"posterior"``, the adapted w(k) (the
corrected model then reproduces θ(k) exactly).

Filter (per robot and joint): with ``noise_scale`` q > 0 the noise-adaptive gain
d(k) = d(k−1) + K (y(k) − d(k−1)), K = q² / (q² + s²), where s = 1.4826 median|y(k) − y(k−1)| / √2
over the last ``window`` raw estimates is a robust noise level (a single step, such as a load
change, moves one difference and not the median): K ≈ 1 while the estimate is clean, ≪ 1 when
measurement noise dominates. The filter starts at zero and holds it until 4 raw estimates exist.
Then β (``filter``) filters the result: d(k) = β d(k−1) + (1 − β) d(k). ``noise_scale=None``
uses the raw estimate.

Per-robot validity: a robot whose measurement was missing or rejected, whose adaptation update
was skipped, or whose raw estimate is not finite applies zero offset for that sample, and its
filter state and noise window are held (nothing from the faulty sample enters them); other
robots are not affected.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from nnmpc.estimation.input_offset import solve_input_offset
from nnmpc.predictors.base import JointPredictionModel, OffsetModel

__all__ = ["DisturbanceEstimator", "InputDisturbance", "NoDisturbance", "OutputResidual", "Transition",
           "noise_adaptive_gain"]

log = logging.getLogger(__name__)

WEIGHTS = ("prior", "posterior")


def noise_adaptive_gain(window: torch.Tensor, scale: float) -> torch.Tensor:
    """K = q² / (q² + s²) (B, n) from raw estimates ``window`` (B, W, n), oldest first, NaN where
    a robot has fewer than W yet, and ``scale`` q: s = 1.4826 median_k |y(k) − y(k−1)| / √2 is a
    robust per-joint standard deviation of white noise on y (the lower median, over the robot's
    available differences)."""
    diffs = (window[:, 1:] - window[:, :-1]).abs()
    s = (1.4826 / math.sqrt(2.0)) * torch.nanmedian(diffs, dim=1).values
    q2 = float(scale) ** 2
    return q2 / (q2 + s * s)


@dataclass
class Transition:
    """The last measured transition for B robots: θ(k) (B, n), θ(k−1), θ(k−2) (B, n) rad,
    u(k−1), u(k−2) (B, n), and ``available`` (B,) bool: the robot has all of them (its last two
    measurements were valid)."""

    theta: torch.Tensor
    theta_1: torch.Tensor
    theta_2: torch.Tensor
    u_1: torch.Tensor
    u_2: torch.Tensor
    available: torch.Tensor


class DisturbanceEstimator(ABC):
    """Base class: the filter, the per-robot state and how the offset reaches the model.

    Args:
        weights: ``"prior"`` or ``"posterior"`` (see the module docstring).
        filter: β in [0, 1).
        noise_scale: q > 0 (input units for ``input``, target units for ``residual``) or None.
        window: W >= 3 raw estimates in the noise level.
    """

    #: which offset of the model's predictions carries the estimate: ``"input"`` (added to u(k)
    #: and u(k−1), input units), ``"output"`` (added to each one-step output, target units), or
    #: None (the estimator applies nothing)
    offset_kind: str | None = None

    def __init__(self, weights: str = "prior", filter: float = 0.0, noise_scale: float | None = 1.5,
                 window: int = 16):
        if weights not in WEIGHTS:
            raise ValueError(f"disturbance.weights={weights!r} is invalid: allowed one of {list(WEIGHTS)}")
        if not (isinstance(filter, (int, float)) and 0.0 <= float(filter) < 1.0):
            raise ValueError(f"disturbance.filter={filter!r} is invalid: allowed [0, 1)")
        if noise_scale is not None and not (isinstance(noise_scale, (int, float)) and math.isfinite(noise_scale)
                                            and noise_scale > 0):
            raise ValueError(f"disturbance.noise_scale={noise_scale!r} is invalid: allowed > 0 (or null: off)")
        if int(window) != window or window < 3:
            raise ValueError(f"disturbance.window={window!r} is invalid: allowed an integer >= 3")
        self.weights = weights
        self.beta = float(filter)
        self.noise_scale = None if noise_scale is None else float(noise_scale)
        self.window = int(window)
        self.model: OffsetModel | None = None
        self.u_max: torch.Tensor | None = None
        self.reset()

    #: the name in ``conf/disturbance/`` and in the metrics
    config_name = "none"

    @property
    def name(self) -> str:
        """The estimate in force: ``config_name``, or ``"none"`` when inactive."""
        return self.config_name if self.active else "none"

    @property
    def active(self) -> bool:
        return self.model is not None and self.offset_kind is not None

    def attach(self, model: JointPredictionModel, u_max: torch.Tensor) -> DisturbanceEstimator:
        """Use ``model`` (which must hold offsets) with input bounds ``u_max`` (n,); a model that
        cannot (the oracle) makes the estimator inactive, with a warning. Returns self."""
        if self.offset_kind is not None and not isinstance(model, OffsetModel):
            log.warning("disturbance=%s: the %s model takes no offset; ignored (none)", self.config_name,
                        type(model).__name__)
            self.model = None
        else:
            self.model = model if isinstance(model, OffsetModel) else None
        self.u_max = u_max
        self.reset()
        return self

    def reset(self) -> None:
        """Forget the estimate."""
        self.offset: torch.Tensor | None = None  # d(k) applied (B, n); None: no correction yet
        self.state: torch.Tensor | None = None  # filtered estimate (B, n), held over unusable samples
        self.has_state: torch.Tensor | None = None  # (B,) bool
        self.raw_window: torch.Tensor | None = None  # (B, W, n) raw estimates, oldest first, NaN-padded
        self.count: torch.Tensor | None = None  # (B,) raw estimates in the window
        self.gain: torch.Tensor | None = None  # K (B, n) of the last update
        self._pending: tuple[torch.Tensor | None, torch.Tensor | None] = (None, None)  # the prior raw estimate
        self._apply(None)

    def _apply(self, d: torch.Tensor | None) -> None:
        self.offset = d

    def offsets(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(output offset, input offset) (B, n) or None each: d(k) as the NMPC problem and the
        prediction carry it (:class:`~nnmpc.mpc.rollout.MPCProblem`); both None while inactive."""
        if not self.active or self.offset is None:
            return None, None
        return (self.offset, None) if self.offset_kind == "output" else (None, self.offset)

    def observe(self, tr: Transition | None) -> None:
        """Sample k's transition, before adaptation: with ``prior`` weights the raw estimate is
        taken now (the weights in force when x̂(k) was predicted)."""
        self._pending = (None, None)
        if tr is not None and self.weights == "prior":
            self._pending = self.raw(tr)

    def adapted(self, tr: Transition | None, usable: torch.Tensor) -> None:
        """After adaptation: d(k) from the raw estimate (``posterior`` weights: taken now, with
        the adapted weights) on the ``usable`` (B,) robots (valid measurement, no skipped
        adaptation row, finite raw estimate); see :meth:`update`."""
        y, ok = self._pending
        if tr is not None and self.weights == "posterior":
            y, ok = self.raw(tr)
        self._pending = (None, None)
        self.update(y, usable & ok if ok is not None else usable)

    @abstractmethod
    def _raw(self, model: OffsetModel, tr: Transition) -> torch.Tensor:
        """The raw estimate y(k) (B, n) at the transition, with the weights in force now."""

    def raw(self, tr: Transition) -> tuple[torch.Tensor | None, torch.Tensor]:
        """(y (B, n) or None, usable (B,) bool): the raw estimate where the transition is
        available and the estimate finite; no gradient flows."""
        if not self.active or not bool(tr.available.any()):
            return None, torch.zeros_like(tr.available)
        assert self.model is not None
        with torch.no_grad():
            y = self._raw(self.model, tr)
        ok = tr.available & torch.isfinite(y).all(-1)
        return torch.where(ok[:, None], y, torch.zeros_like(y)), ok

    def update(self, y: torch.Tensor | None, usable: torch.Tensor) -> None:
        """d(k) from the raw estimate ``y`` (B, n) on the ``usable`` (B,) robots (see the module
        docstring); the others apply zero and hold their filter."""
        if not self.active:
            return
        if y is None or not bool(usable.any()):
            self._apply(torch.zeros_like(self.offset) if self.offset is not None else None)
            return
        b, n = y.shape
        if self.state is None or self.state.shape != y.shape:
            self.state = torch.zeros_like(y)
            self.has_state = torch.zeros(b, dtype=torch.bool, device=y.device)
            self.raw_window = torch.full((b, self.window, n), math.nan, dtype=y.dtype, device=y.device)
            self.count = torch.zeros(b, dtype=torch.long, device=y.device)
        assert self.has_state is not None and self.raw_window is not None and self.count is not None
        rows = usable[:, None]
        prev = self.state
        est = y
        if self.noise_scale is not None:
            shifted = torch.cat([self.raw_window[:, 1:], y[:, None]], 1)
            self.raw_window = torch.where(rows[:, :, None], shifted, self.raw_window)
            self.count = torch.where(usable, (self.count + 1).clamp_max(self.window), self.count)
            gain = noise_adaptive_gain(self.raw_window, self.noise_scale)
            ready = (self.count >= min(4, self.window))[:, None]  # < 3 differences: hold zero
            gain = torch.where(ready, gain, torch.zeros_like(gain))
            est = prev + gain * (y - prev)  # prev is zero until the first update
            self.gain = torch.where(rows, gain, self.gain if self.gain is not None else torch.zeros_like(gain))
        if self.beta > 0.0:
            filtered = self.beta * prev + (1.0 - self.beta) * est
            est = torch.where(self.has_state[:, None] | (self.noise_scale is not None), filtered, est)
        self.state = torch.where(rows, est, prev)
        self.has_state = self.has_state | usable
        self._apply(torch.where(rows, self.state, torch.zeros_like(self.state)))


class NoDisturbance(DisturbanceEstimator):
    """``disturbance=none``: the paper, no estimate."""

    offset_kind = None

    def _raw(self, model: OffsetModel, tr: Transition) -> torch.Tensor:  # pragma: no cover - inactive
        raise RuntimeError("NoDisturbance has no estimate")


class InputDisturbance(DisturbanceEstimator):
    """``disturbance=input``: the input offset (B, n) that makes the model reproduce θ(k),
    within ±u_max (see the module docstring)."""

    offset_kind = "input"
    config_name = "input"

    def _raw(self, model: OffsetModel, tr: Transition) -> torch.Tensor:
        u_2 = tr.u_2 if model.uses_previous_input else None
        bound = self.u_max if self.u_max is not None else torch.tensor(math.inf)
        return solve_input_offset(model, tr.theta, tr.theta_1, tr.theta_2, tr.u_1, u_2, start=self.offset, bound=bound)


class OutputResidual(DisturbanceEstimator):
    """``disturbance=residual``: the output offset x(k) − w φ(k−1) (B, n) in target units."""

    offset_kind = "output"
    config_name = "residual"

    def _raw(self, model: OffsetModel, tr: Transition) -> torch.Tensor:
        u_2 = tr.u_2 if model.uses_previous_input else None
        return model.target_of(tr.theta, tr.theta_1) - model.output(tr.theta_1, tr.theta_2, tr.u_1, u_2)
