"""The NMPC cost: eq. [4] of the paper plus penalty forms of its constraints (SPEC §8).

Each term is one module whose ``forward(prediction)`` returns an **unreduced** (B, N_P) tensor,
already multiplied by its weight; the objective :class:`MPCCost` sums the terms over the horizon
and returns a per-term breakdown for logging. Constants are buffers, so ``.to(device)`` works.

Terms (j = 1 … N_P, all distances in m):

- :class:`TrackingCost`, eq. [4] first part: Q (e^{D_P} − e^{D_Pmin}) / (e^{D_Pmax} − e^{D_Pmin}),
  D_P = √(‖p − p_d‖² + ε²) − ε (ε = 1 mm; ε = 0 is the paper's exact, kinked cost), clamped to
  [D_Pmin, D_Pmax] = [0, 2.4].
- :class:`ObstacleCost`, eq. [4] second part:
  R (e^{−D_O} − e^{−D_Omax}) / (e^{−D_Omin} − e^{−D_Omax}), D_O the smallest link–obstacle
  surface distance (or its soft minimum), clamped to [D_Omin, D_Omax] = [0, 1.2]. Zero without
  obstacles.
- :class:`JointVelocityPenalty`, constraint [6]: |θ̇_i| ≤ 400°/s with θ̇(k+j) ≈ (θ̂(k+j) − θ̂(k+j−1))/T
  and θ̂(k) = θ(k).
- :class:`JointLimitPenalty`: lower_i ≤ θ̂_i ≤ upper_i (±170°, SPEC §2).
- :class:`ClearancePenalty` (beyond the paper, on by default): D_O ≥ d_safe = 0.05 m, applied to
  every link–obstacle pair (the feasible set is the same as for D_O itself).

Every penalty has the form weight · Σ relu(violation)²: exactly zero strictly inside its
constraint (and on its boundary), positive outside, C¹ everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from torch import nn

from nnmpc.mpc.rollout import Prediction

__all__ = [
    "ClearancePenalty",
    "CostTerm",
    "JointLimitPenalty",
    "JointVelocityPenalty",
    "MPCCost",
    "ObstacleCost",
    "TrackingCost",
    "build_cost",
]


class CostTerm(nn.Module):
    """Base class: ``forward(prediction) -> (B, N_P)`` weighted, unreduced values."""

    def forward(self, prediction: Prediction) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


def _check_range(name: str, lo: float, hi: float) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"cost.{name}: need finite min < max, got [{lo}, {hi}]")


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
        _check_range("d_p", d_min, d_max)
        if not epsilon >= 0:
            raise ValueError(f"cost.epsilon: must be >= 0, got {epsilon}")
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
        smoothing: τ in m. 0 (default): D_O is the exact minimum over all link–obstacle pairs.
            τ > 0: the soft minimum −τ log Σ exp(−d/τ), which is smooth where two pairs tie (the
            exact minimum has a kink there that stalls gradient solvers, like the kink of D_P at
            0) and lies below the exact minimum by at most τ log(L·M).
    """

    def __init__(
        self, weight: float = 0.9, d_min: float = 0.0, d_max: float = 1.2, smoothing: float = 0.0
    ):
        super().__init__()
        _check_range("d_o", d_min, d_max)
        if not smoothing >= 0:
            raise ValueError(f"cost.d_o_smoothing: must be >= 0, got {smoothing}")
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
    """weight · Σ_i relu(|θ̇_i| − θ̇_max)² per step, constraint [6] (B, N_P); θ̇ in rad/s.

    Args:
        sample_time: T in s (θ̇(k+j) ≈ (θ̂(k+j) − θ̂(k+j−1)) / T, θ̂(k) = θ(k)).
        limit_deg: θ̇_max in °/s (400).
        weight: in (rad/s)⁻².
    """

    def __init__(self, sample_time: float = 0.5, limit_deg: float = 400.0, weight: float = 10.0):
        super().__init__()
        if not sample_time > 0:
            raise ValueError(f"cost.sample_time: must be > 0, got {sample_time}")
        if not limit_deg > 0:
            raise ValueError(f"cost.velocity_limit_deg: must be > 0, got {limit_deg}")
        self.sample_time, self.weight = float(sample_time), float(weight)
        self.limit = math.radians(limit_deg)

    def velocity(self, prediction: Prediction) -> torch.Tensor:
        """Finite-difference joint velocities (B, N_P, n) rad/s."""
        th = prediction.theta
        prev = torch.cat([prediction.theta_now[:, None], th[:, :-1]], 1)
        return (th - prev) / self.sample_time

    def forward(self, prediction: Prediction) -> torch.Tensor:
        v = (self.velocity(prediction).abs() - self.limit).clamp_min(0.0)
        return self.weight * (v * v).sum(-1)


class JointLimitPenalty(CostTerm):
    """weight · Σ_i (relu(θ̂_i − upper_i)² + relu(lower_i − θ̂_i)²) per step (B, N_P); rad.

    Args:
        lower, upper: (n,) joint limits in rad (buffers).
        weight: in rad⁻².
    """

    lower: torch.Tensor
    upper: torch.Tensor

    def __init__(self, lower: torch.Tensor, upper: torch.Tensor, weight: float = 1000.0):
        super().__init__()
        lower = torch.as_tensor(lower, dtype=torch.float64)
        upper = torch.as_tensor(upper, dtype=torch.float64)
        if lower.shape != upper.shape or lower.dim() != 1 or not bool((upper > lower).all()):
            raise ValueError(f"cost.joint_limits: need (n,) lower < upper, got {lower} and {upper}")
        self.weight = float(weight)
        self.register_buffer("lower", lower)
        self.register_buffer("upper", upper)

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
        if not d_safe >= 0:
            raise ValueError(f"cost.d_safe: must be >= 0, got {d_safe}")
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
        terms: name → :class:`CostTerm` (each already weighted).

    ``forward(prediction)`` returns (total (B,), breakdown {name: (B, N_P)}).
    """

    def __init__(self, terms: Mapping[str, CostTerm]):
        super().__init__()
        if not terms:
            raise ValueError("cost: needs at least one term")
        self.terms = nn.ModuleDict(dict(terms))

    def forward(self, prediction: Prediction) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        parts = {name: term(prediction) for name, term in self.terms.items()}
        it = iter(parts.values())
        per_step = next(it)
        for p in it:
            per_step = per_step + p
        return per_step.sum(-1), parts


def build_cost(
    sample_time: float = 0.5,
    Q: float = 10.0,
    R: float = 0.9,
    d_p_min: float = 0.0,
    d_p_max: float = 2.4,
    d_o_min: float = 0.0,
    d_o_max: float = 1.2,
    epsilon: float = 1e-3,
    d_o_smoothing: float = 1e-3,
    velocity_limit_deg: float | None = 400.0,
    velocity_weight: float = 10.0,
    joint_limit_deg: float | None = 170.0,
    joint_limit_weight: float = 1000.0,
    n_joints: int = 4,
    clearance: bool = True,
    d_safe: float = 0.05,
    clearance_weight: float = 1.0e4,
) -> MPCCost:
    """The SPEC §8 cost (the ``cost`` Hydra group's target; ``sample_time`` comes at run time).

    ``clearance=False`` gives the paper-pure cost [4] with its constraints [6] and joint limits;
    ``velocity_limit_deg=None`` / ``joint_limit_deg=None`` drop those penalties. Joint limits are
    symmetric, ±``joint_limit_deg`` for each of ``n_joints`` joints.
    """
    terms: dict[str, CostTerm] = {
        "tracking": TrackingCost(Q, d_p_min, d_p_max, epsilon),
        "obstacle": ObstacleCost(R, d_o_min, d_o_max, d_o_smoothing),
    }
    if velocity_limit_deg is not None:
        terms["joint_velocity"] = JointVelocityPenalty(
            sample_time, velocity_limit_deg, velocity_weight
        )
    if joint_limit_deg is not None:
        lim = torch.full((n_joints,), math.radians(joint_limit_deg), dtype=torch.float64)
        terms["joint_limits"] = JointLimitPenalty(-lim, lim, joint_limit_weight)
    if clearance:
        terms["clearance"] = ClearancePenalty(d_safe, clearance_weight)
    return MPCCost(terms)
