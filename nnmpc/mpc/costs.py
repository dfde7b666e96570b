"""The NMPC cost: eq. [4] of the paper plus penalty forms of its constraints (SPEC §8).

Each term is one class whose ``forward(prediction)`` returns an **unreduced** (B, N_P) tensor,
already multiplied by its weight; :class:`MPCCost` sums the terms over the horizon and returns a
per-term breakdown for logging. Constants are buffers, so ``.to(device)`` works. The cost config
(``conf/cost/*.yaml``) is a dict of terms, each a ``_target_`` with its weight and constants;
:func:`build_cost` instantiates them in a loop and binds each to the robot (a term needs one
class and one YAML entry; ``cost.terms.<name>=null`` drops a term).

Terms (j = 1 … N_P, all distances in m):

- :class:`TrackingCost`, eq. [4] first part: Q (e^{D_P} − e^{D_Pmin}) / (e^{D_Pmax} − e^{D_Pmin}),
  D_P = √(‖p − p_d‖² + ε²) − ε (ε = 1 mm; ε = 0 is the paper's exact, kinked cost), clamped to
  [D_Pmin, D_Pmax] = [0, 2.4].
- :class:`ObstacleCost`, eq. [4] second part:
  R (e^{−D_O} − e^{−D_Omax}) / (e^{−D_Omin} − e^{−D_Omax}), D_O the smallest capsule–obstacle
  surface distance (or its soft minimum), clamped to [D_Omin, D_Omax] = [0, 1.2]. Zero without
  obstacles.
- :class:`JointVelocityPenalty`, constraint [6]: |θ̇_i| ≤ θ̇_max,i (400°/s for the paper's arm;
  the URDF's velocity limits by default) with θ̇(k+j) ≈ (θ̂(k+j) − θ̂(k+j−1))/T and θ̂(k) = θ(k).
- :class:`JointLimitPenalty`: lower_i ≤ θ̂_i ≤ upper_i, per joint from the robot (±170° for the
  paper's arm, SPEC §2; asymmetric where the URDF says so).
- :class:`ClearancePenalty` (beyond the paper, on by default): D_O ≥ d_safe = 0.05 m, applied to
  every capsule–obstacle pair (the feasible set is the same as for D_O itself).

Every penalty has the form weight · Σ relu(violation)²: exactly zero strictly inside its
constraint (and on its boundary), positive outside, C¹ everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from nnmpc.errors import ConfigError
from nnmpc.mpc.rollout import Prediction

__all__ = [
    "ClearancePenalty",
    "CostContext",
    "CostTerm",
    "JointLimitPenalty",
    "JointVelocityPenalty",
    "MPCCost",
    "ObstacleCost",
    "TrackingCost",
    "build_cost",
    "paper_cost",
]


@dataclass(frozen=True)
class CostContext:
    """What cost terms may need from the robot and the sampling, given at build time.

    sample_time: T, s. lower, upper: (n,) joint position limits, rad. velocity_limits: (n,)
    rad/s (inf where the URDF gives none).
    """

    sample_time: float
    lower: torch.Tensor
    upper: torch.Tensor
    velocity_limits: torch.Tensor

    @classmethod
    def of(cls, robot: Any, sample_time: float) -> CostContext:
        """The context of a robot (anything with a ``description``: see :mod:`nnmpc.robot`)."""
        d = robot.description
        return cls(float(sample_time), d.lower.clone(), d.upper.clone(), d.velocity_limits.clone())


class CostTerm(nn.Module):
    """Base class: ``forward(prediction) -> (B, N_P)`` weighted, unreduced values.

    :meth:`bind` receives the :class:`CostContext` once, after construction (terms that need the
    robot's limits or the sample time read them there)."""

    def bind(self, context: CostContext) -> None:  # noqa: B027 - optional hook
        """Take what the term needs from the robot and the sampling (default: nothing)."""

    def forward(self, prediction: Prediction) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


def _check_range(lo: float, hi: float) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"d_max={hi!r} is invalid: allowed finite and > d_min={lo!r}")


def _check_weight(weight: float) -> None:
    if not (math.isfinite(weight) and weight >= 0):
        raise ValueError(f"weight={weight!r} is invalid: allowed a finite number >= 0")


class TrackingCost(CostTerm):
    """Q (e^{D_P} − e^{D_Pmin}) / (e^{D_Pmax} − e^{D_Pmin}) per step, eq. [4] (B, N_P).

    Args:
        weight: Q (SPEC §8: 10).
        d_min, d_max: D_Pmin, D_Pmax in m (0, 2.4); D_P is clamped to this range.
        epsilon: smoothing ε in m of D_P = √(‖p − p_d‖² + ε²) − ε (1 mm; 0 = the paper's cost).
    """

    def __init__(
        self, weight: float = 10.0, d_min: float = 0.0, d_max: float = 2.4, epsilon: float = 1e-3
    ):
        super().__init__()
        _check_weight(weight)
        _check_range(d_min, d_max)
        if not epsilon >= 0:
            raise ValueError(f"epsilon={epsilon!r} is invalid: allowed >= 0 m")
        self.weight, self.d_min, self.d_max, self.epsilon = (
            float(weight),
            float(d_min),
            float(d_max),
            float(epsilon),
        )
        self.scale = self.weight / (math.exp(self.d_max) - math.exp(self.d_min))
        self.offset = math.exp(self.d_min)

    def distance(self, prediction: Prediction) -> torch.Tensor:
        """Smoothed D_P (B, N_P) m, not clamped."""
        diff = prediction.ee - prediction.desired
        sq = (diff * diff).sum(-1)
        if self.epsilon == 0.0:
            return sq.sqrt()
        return (sq + self.epsilon**2).sqrt() - self.epsilon

    def forward(self, prediction: Prediction) -> torch.Tensor:
        d = self.distance(prediction).clamp(self.d_min, self.d_max)
        # = scale (e^{D_P} − e^{D_Pmin}), written so that it is exactly 0 at D_Pmin
        return (self.scale * self.offset) * torch.expm1(d - self.d_min)


class ObstacleCost(CostTerm):
    """R (e^{−D_O} − e^{−D_Omax}) / (e^{−D_Omin} − e^{−D_Omax}) per step, eq. [4] (B, N_P).

    Args:
        weight: R (SPEC §8: 0.9).
        d_min, d_max: D_Omin, D_Omax in m (0, 1.2); D_O is clamped to this range, so the term is
            0 beyond D_Omax (and without obstacles) and R at contact or penetration.
        smoothing: τ in m (1 mm). 0: D_O is the exact minimum over all capsule–obstacle pairs.
            τ > 0: the soft minimum −τ log Σ exp(−d/τ), which is smooth where two pairs tie (the
            exact minimum has a kink there that stalls gradient solvers, like the kink of D_P at
            0) and lies below the exact minimum by at most τ log(C·M).
    """

    def __init__(
        self, weight: float = 0.9, d_min: float = 0.0, d_max: float = 1.2, smoothing: float = 1e-3
    ):
        super().__init__()
        _check_weight(weight)
        _check_range(d_min, d_max)
        if not smoothing >= 0:
            raise ValueError(f"smoothing={smoothing!r} is invalid: allowed >= 0 m")
        self.weight, self.d_min, self.d_max = float(weight), float(d_min), float(d_max)
        self.smoothing = float(smoothing)
        self.scale = self.weight / (math.exp(-self.d_min) - math.exp(-self.d_max))
        self.offset = math.exp(-self.d_max)

    def distance(self, prediction: Prediction) -> torch.Tensor:
        """D_O (B, N_P) m, exact or soft minimum, not clamped (+inf without obstacles)."""
        d = prediction.distances
        if self.smoothing == 0.0 or d.shape[-1] == 0:
            return prediction.clearance
        tau = self.smoothing
        return -tau * torch.logsumexp(d.flatten(2) * (-1.0 / tau), -1)

    def forward(self, prediction: Prediction) -> torch.Tensor:
        d = self.distance(prediction).clamp(self.d_min, self.d_max)
        # = scale (e^{−D_O} − e^{−D_Omax}), written so that it is exactly 0 at D_Omax
        return (self.scale * self.offset) * torch.expm1(self.d_max - d)


class JointVelocityPenalty(CostTerm):
    """weight · Σ_i relu(|θ̇_i| − θ̇_max,i)² per step, constraint [6] (B, N_P); θ̇ in rad/s.

    Args:
        limit_deg: θ̇_max in °/s for every joint (the paper: 400), or None: the robot's
            per-joint velocity limits (the URDF's).
        weight: in (rad/s)⁻².

    The sample time T (θ̇(k+j) ≈ (θ̂(k+j) − θ̂(k+j−1)) / T, θ̂(k) = θ(k)) and the robot's limits
    come from :meth:`bind`.
    """

    limit: torch.Tensor

    def __init__(self, limit_deg: float | None = None, weight: float = 10.0):
        super().__init__()
        _check_weight(weight)
        if limit_deg is not None and not (math.isfinite(limit_deg) and limit_deg > 0):
            raise ValueError(f"limit_deg={limit_deg!r} is invalid: allowed > 0 deg/s (or null: the robot's)")
        self.limit_deg, self.weight = limit_deg, float(weight)
        self.sample_time = 0.0
        self.register_buffer("limit", torch.zeros(0, dtype=torch.float64))

    def bind(self, context: CostContext) -> None:
        self.sample_time = float(context.sample_time)
        if self.limit_deg is None:
            limit = context.velocity_limits.to(torch.float64)
        else:
            limit = torch.full_like(context.velocity_limits, math.radians(self.limit_deg), dtype=torch.float64)
        self.limit = limit.to(device=self.limit.device)

    def velocity(self, prediction: Prediction) -> torch.Tensor:
        """Finite-difference joint velocities (B, N_P, n) rad/s."""
        th = prediction.theta
        prev = torch.cat([prediction.theta_now[:, None], th[:, :-1]], 1)
        return (th - prev) / self.sample_time

    def forward(self, prediction: Prediction) -> torch.Tensor:
        if not self.sample_time > 0:
            raise RuntimeError("JointVelocityPenalty: bind() it to a CostContext first")
        v = (self.velocity(prediction).abs() - self.limit).clamp_min(0.0)
        return self.weight * (v * v).sum(-1)


class JointLimitPenalty(CostTerm):
    """weight · Σ_i (relu(θ̂_i − upper_i)² + relu(lower_i − θ̂_i)²) per step (B, N_P); rad.

    Args:
        weight: in rad⁻².
        margin: rad kept inside each limit (lower + margin, upper − margin).
        lower, upper: (n,) joint limits in rad; None (default): the robot's, from :meth:`bind`.
    """

    lower: torch.Tensor
    upper: torch.Tensor

    def __init__(self, weight: float = 1000.0, margin: float = 0.0, lower: torch.Tensor | None = None,
                 upper: torch.Tensor | None = None):
        super().__init__()
        _check_weight(weight)
        if not (math.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin={margin!r} is invalid: allowed >= 0 rad")
        self.weight, self.margin = float(weight), float(margin)
        self.register_buffer("lower", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("upper", torch.zeros(0, dtype=torch.float64))
        if lower is not None or upper is not None:
            if lower is None or upper is None:
                raise ValueError("lower and upper: give both or neither (neither: the robot's limits)")
            self._set(torch.as_tensor(lower, dtype=torch.float64), torch.as_tensor(upper, dtype=torch.float64))
        self._given = lower is not None

    def _set(self, lower: torch.Tensor, upper: torch.Tensor) -> None:
        lower, upper = lower + self.margin, upper - self.margin
        if lower.shape != upper.shape or lower.dim() != 1 or not bool((upper > lower).all()):
            raise ValueError(f"joint limits: need (n,) lower < upper (after margin={self.margin}), got "
                             f"{lower.tolist()} and {upper.tolist()}")
        self.lower = lower.to(device=self.lower.device, dtype=self.lower.dtype)
        self.upper = upper.to(device=self.upper.device, dtype=self.upper.dtype)

    def bind(self, context: CostContext) -> None:
        if not self._given:
            self._set(context.lower.to(torch.float64), context.upper.to(torch.float64))

    def forward(self, prediction: Prediction) -> torch.Tensor:
        th = prediction.theta
        over = (th - self.upper).clamp_min(0.0)
        under = (self.lower - th).clamp_min(0.0)
        return self.weight * (over * over + under * under).sum(-1)


class ClearancePenalty(CostTerm):
    """weight · Σ_{links, obstacles} relu(d_safe − d)² per step (B, N_P); SPEC §8 D_O ≥ d_safe.

    Args:
        d_safe: required clearance in m (0.05).
        weight: in m⁻².
    """

    def __init__(self, d_safe: float = 0.05, weight: float = 1.0e4):
        super().__init__()
        _check_weight(weight)
        if not d_safe >= 0:
            raise ValueError(f"d_safe={d_safe!r} is invalid: allowed >= 0 m")
        self.d_safe, self.weight = float(d_safe), float(weight)

    def forward(self, prediction: Prediction) -> torch.Tensor:
        d = prediction.distances
        if d.shape[-1] == 0:
            return prediction.clearance.new_zeros(prediction.clearance.shape)
        v = (self.d_safe - d).clamp_min(0.0)
        return self.weight * (v * v).flatten(2).sum(-1)


class MPCCost(nn.Module):
    """The NMPC objective J: the sum of its terms over the horizon (SPEC §8).

    Args:
        terms: name → :class:`CostTerm` (each already weighted); None entries are left out.

    ``forward(prediction)`` returns (total (B,), breakdown {name: (B, N_P)}).
    """

    def __init__(self, terms: Mapping[str, CostTerm | None]):
        super().__init__()
        kept = {name: term for name, term in dict(terms).items() if term is not None}
        if not kept:
            raise ValueError("cost.terms: needs at least one term")
        self.terms = nn.ModuleDict(kept)

    def bind(self, context: CostContext) -> MPCCost:
        """Bind every term to the robot and sampling; returns self."""
        for term in self.terms.values():
            term.bind(context)  # type: ignore[operator]
        return self

    def forward(self, prediction: Prediction) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        parts = {name: term(prediction) for name, term in self.terms.items()}
        it = iter(parts.values())
        per_step = next(it)
        for p in it:
            per_step = per_step + p
        return per_step.sum(-1), parts


def build_cost(cfg: Mapping[str, Any], context: CostContext) -> MPCCost:
    """The cost of a ``cost`` config: ``terms`` is a dict name → ``{_target_: <CostTerm>, …}``
    (or null, to leave the term out), instantiated in a loop and bound to ``context``. Errors
    name the term's key (``cost.terms.<name>``)."""
    from hydra.utils import instantiate

    terms_cfg = cfg.get("terms") if hasattr(cfg, "get") else None
    if not terms_cfg:
        raise ConfigError("cost.terms: needs a dict of terms, each {_target_: ..., weight: ...}")
    terms: dict[str, CostTerm] = {}
    for name, term_cfg in terms_cfg.items():
        if term_cfg is None:
            continue
        try:
            term = instantiate(term_cfg)
            if not isinstance(term, CostTerm):
                raise TypeError(f"{type(term).__name__} is not a CostTerm")
            term.bind(context)
        except Exception as exc:  # Hydra wraps constructor errors; name the key either way
            cause = exc.__cause__ or exc
            raise ConfigError(f"cost.terms.{name}: {cause}") from exc
        terms[name] = term
    return MPCCost(terms)


def paper_cost(context: CostContext, clearance: bool = True) -> MPCCost:
    """SPEC §8's cost with its default constants (as ``conf/cost/paper.yaml``), bound to
    ``context``; ``clearance=False`` is the paper-pure cost (for scripts and tests)."""
    terms: dict[str, CostTerm | None] = {
        "tracking": TrackingCost(),
        "obstacle": ObstacleCost(),
        "joint_velocity": JointVelocityPenalty(),
        "joint_limits": JointLimitPenalty(),
        "clearance": ClearancePenalty() if clearance else None,
    }
    return MPCCost(terms).bind(context)
