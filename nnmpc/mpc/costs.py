"""The NMPC cost: eq. [4] of the paper plus penalty forms of its constraints (docs/model.md#nmpc).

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
  paper's arm, docs/model.md#frames; asymmetric where the URDF says so).
- :class:`ClearancePenalty` (beyond the paper, on by default): D_O ≥ d_safe = 0.05 m, applied to
  every capsule–obstacle pair (the feasible set is the same as for D_O itself).
- :class:`PostureCost` (redundancy): weight · Σ_i (θ̂_i − θ_nom,i)², a small pull toward a nominal
  posture (the robot's θ0) that fixes the null-space motion of an arm with more joints than task
  dimensions; on by default only for such arms (``active: auto``).
- :class:`ToolOrientationPenalty` (optional): weight · relu(cos α − z_toolᵀ a)², the tool's z axis
  held within a cone of half-angle α around a direction a (the Panda's hand pointing down).

Every penalty has the form weight · Σ relu(violation)²: exactly zero strictly inside its
constraint (and on its boundary), positive outside, C¹ everywhere.

Derivatives for the solvers: :meth:`CostTerm.second_order` takes the prediction and its
derivatives in the d decision variables (:class:`~nnmpc.mpc.rollout.PredictionJet`) and returns
the term's values, gradient and generalized Gauss–Newton Hessian: the exact Hessian of the term
in the predicted quantities it reads (EE position, distances, angles), pulled back through their
Jacobians (J_fᵀ ∇²_f c J_f; the curvature of the model, the kinematics and the distances is left
out). Each term of this module writes it in closed form (a penalty weight·Σ r² gives
2·weight·Σ J_rᵀ J_r); a term without one gets :func:`autograd_second_order`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any

import torch
from hydra.utils import instantiate
from torch import nn

from nnmpc.errors import ConfigError
from nnmpc.mpc.rollout import Prediction, PredictionJet
from nnmpc.params import Rule, above, checked, ge, gt, interval

__all__ = [
    "ClearancePenalty",
    "CostContext",
    "CostTerm",
    "JointLimitPenalty",
    "JointVelocityPenalty",
    "MPCCost",
    "ObstacleCost",
    "PostureCost",
    "ToolOrientationPenalty",
    "TrackingCost",
    "autograd_second_order",
    "build_cost",
    "paper_cost",
]


@dataclass(frozen=True)
class CostContext:
    """What cost terms may need from the robot and the sampling, given at build time.

    sample_time: T, s. lower, upper: (n,) joint position limits, rad. velocity_limits: (n,)
    rad/s (inf where the URDF gives none). theta0: (n,) the robot's start posture, rad (the
    posture term's default nominal), or None. kinematics: the arm's
    :class:`~nnmpc.robot.kinematics.SerialChainKinematics` (terms that need more than the
    prediction's EE position, e.g. the tool's orientation), or None.
    """

    sample_time: float
    lower: torch.Tensor
    upper: torch.Tensor
    velocity_limits: torch.Tensor
    theta0: torch.Tensor | None = None
    kinematics: Any = None

    @classmethod
    def of(cls, robot: Any, sample_time: float) -> CostContext:
        """The context of a robot (anything with a ``description``: see :mod:`nnmpc.robot`)."""
        d = robot.description
        theta0 = getattr(robot, "run_defaults", {}).get("theta0")
        return cls(float(sample_time), d.lower.clone(), d.upper.clone(), d.velocity_limits.clone(),
                   None if theta0 is None else torch.as_tensor(theta0, dtype=torch.float64).clone(),
                   getattr(robot, "kinematics", None))

    @property
    def n_joints(self) -> int:
        return int(self.lower.shape[0])


#: values (B, N_P), gradient (B, d) and Hessian (B, d, d) of a cost term in d decision
#: variables; None: zero (a penalty with nothing active)
SecondOrder = tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]


class CostTerm(nn.Module):
    """Base class: ``forward(prediction) -> (B, N_P)`` weighted, unreduced values.

    :meth:`bind` receives the :class:`CostContext` once, after construction (terms that need the
    robot's limits or the sample time read them there)."""

    def bind(self, context: CostContext) -> None:  # noqa: B027 - optional hook
        """Take what the term needs from the robot and the sampling (default: nothing)."""

    def forward(self, prediction: Prediction) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """Values (B, N_P), gradient (B, d) and Gauss–Newton Hessian (B, d, d) of the term in the
        decision variables of ``jet`` (see the module docstring). Default: by autograd
        (:func:`autograd_second_order`); the terms of this module override it in closed form."""
        return autograd_second_order(self, prediction, jet)


_FIELDS = ("theta", "inputs", "ee", "distances", "clearance")


def _field_tangent(jet: PredictionJet, prediction: Prediction, name: str) -> torch.Tensor:
    return jet.clearance(prediction) if name == "clearance" else getattr(jet, name)


def _inactive(violation: torch.Tensor) -> bool:
    """No violation of a penalty is nonzero (eager only: its value is then zero and its
    derivatives are skipped; traced graphs always compute them)."""
    return not torch.compiler.is_compiling() and not bool(violation.any())


def _gram(x: torch.Tensor) -> torch.Tensor:
    """Σ over the middle dimensions of x xᵀ: (B, ..., d) → (B, d, d)."""
    flat = x.reshape(x.shape[0], -1, x.shape[-1])
    return flat.transpose(1, 2) @ flat


def autograd_second_order(term: nn.Module, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
    """:meth:`CostTerm.second_order` of any term by autograd: the gradient and the exact
    Hessian of the term in the prediction's fields, contracted with the field derivatives of
    ``jet`` (one Hessian-vector product per decision variable: for terms without a closed form,
    and as the reference of those with one)."""
    d = jet.theta.shape[-1]
    with torch.enable_grad():
        leaves = {f: getattr(prediction, f).detach().requires_grad_(True) for f in _FIELDS}
        pred = Prediction(leaves["theta"], prediction.theta_now, leaves["inputs"], leaves["ee"], prediction.desired,
                          leaves["distances"], leaves["clearance"])
        value = term(pred)
        grads = torch.autograd.grad(value.sum(), list(leaves.values()), create_graph=True, allow_unused=True)
        tangents = [_field_tangent(jet, prediction, f).expand(*leaves[f].shape, d) for f in _FIELDS]
        used = [(g, t) for g, t in zip(grads, tangents, strict=True) if g is not None]

        def contract(vs: list[torch.Tensor | None]) -> torch.Tensor:
            out = value.new_zeros(value.shape[0], d)
            for v, (_, t) in zip(vs, used, strict=True):
                if v is not None:
                    prod = torch.nan_to_num(v.unsqueeze(-1) * t, nan=0.0, posinf=0.0, neginf=0.0)
                    out = out + prod.reshape(prod.shape[0], -1, d).sum(1)
            return out

        grad = contract([g for g, _ in used])
        cols = []
        for k in range(d):
            s_k = sum(((g * torch.nan_to_num(t[..., k], nan=0.0, posinf=0.0, neginf=0.0)).sum() for g, t in used),
                      value.new_zeros(()))
            if not s_k.requires_grad:
                cols.append(value.new_zeros(value.shape[0], d))
                continue
            hv = torch.autograd.grad(s_k, [leaves[f] for f, g in zip(_FIELDS, grads, strict=True) if g is not None],
                                     retain_graph=True, allow_unused=True)
            cols.append(contract(list(hv)))
        hess = torch.stack(cols, -1)
    return value.detach(), grad.detach(), (0.5 * (hess + hess.transpose(1, 2))).detach()


#: a cost weight's range (every term's ``weight``)
WEIGHT = ge(0)
#: :class:`PostureCost`'s ``active``
ACTIVE = Rule(lambda x: x in ("auto", True, False), "auto, true or false")


class TrackingCost(CostTerm):
    """Q (e^{D_P} − e^{D_Pmin}) / (e^{D_Pmax} − e^{D_Pmin}) per step, eq. [4] (B, N_P).

    Args:
        weight: Q (docs/model.md#eq-4: 10).
        d_min, d_max: D_Pmin, D_Pmax in m (0, 2.4); D_P is clamped to this range.
        epsilon: smoothing ε in m of D_P = √(‖p − p_d‖² + ε²) − ε (1 mm; 0 = the paper's cost).
    """

    @checked()
    def __init__(self, weight: Annotated[float, ge(0, "(Q)")] = 10.0, d_min: Annotated[float, ge(0, "m")] = 0.0,
                 d_max: Annotated[float, above("d_min")] = 2.4, epsilon: Annotated[float, ge(0, "m")] = 1e-3):
        super().__init__()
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

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """φ(D_P(e)), e = p − p_d, s = √(‖e‖² + ε²), φ'' = φ' (exponential): the gradient
        φ' e/s and the curvature (φ'/s) I + (φ''/s²) eeᵀ in e, the Hessian of φ at the
        quadratic majorizer D_P ≤ D_P0 + (‖e‖² − ‖e0‖²)/(2 s0) of the concave square root
        (iteratively reweighted least squares). Along e it is φ'/s larger than the exact
        (φ'/s)(I − eeᵀ/s²) + (φ''/s²) eeᵀ: the cost is nearly a norm (kinked but for ε = 1 mm),
        whose tangent model overshoots the kink by far; the majorizer's minimum does not."""
        e = prediction.ee - prediction.desired
        s = ((e * e).sum(-1) + self.epsilon**2).sqrt()
        dist = s - self.epsilon if self.epsilon else s
        dc = dist.clamp(self.d_min, self.d_max)
        k = self.scale * self.offset
        value = k * torch.expm1(dc - self.d_min if self.d_min else dc)
        s = s.clamp_min(torch.finfo(e.dtype).tiny)
        w1 = (value + k) * (dc == dist) / s  # φ'/s (zero where D_P is clamped)
        de = jet.ee  # (B, N_P, 3, d)
        a = (e.unsqueeze(-2) @ de).squeeze(-2)  # eᵀ ∂e (B, N_P, d)
        grad = (w1.unsqueeze(-2) @ a).squeeze(-2)
        flat = de.flatten(1, 2)
        hess = (flat * w1.repeat_interleave(3, 1).unsqueeze(-1)).transpose(1, 2) @ flat
        return value, grad, torch.baddbmm(hess, (a * (w1 / s).unsqueeze(-1)).transpose(1, 2), a)


class ObstacleCost(CostTerm):
    """R (e^{−D_O} − e^{−D_Omax}) / (e^{−D_Omin} − e^{−D_Omax}) per step, eq. [4] (B, N_P).

    Args:
        weight: R (docs/model.md#eq-4: 0.9).
        d_min, d_max: D_Omin, D_Omax in m (0, 1.2); D_O is clamped to this range, so the term is
            0 beyond D_Omax (and without obstacles) and R at contact or penetration.
        smoothing: τ in m (1 mm). 0: D_O is the exact minimum over all capsule–obstacle pairs.
            τ > 0: the soft minimum −τ log Σ exp(−d/τ), which is smooth where two pairs tie (the
            exact minimum has a kink there that stalls gradient solvers, like the kink of D_P at
            0) and lies below the exact minimum by at most τ log(C·M).
    """

    @checked()
    def __init__(self, weight: Annotated[float, ge(0, "(R)")] = 0.9, d_min: Annotated[float, ge(0, "m")] = 0.0,
                 d_max: Annotated[float, above("d_min")] = 1.2, smoothing: Annotated[float, ge(0, "m")] = 1e-3):
        super().__init__()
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

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """φ(D_O(d)) with the soft minimum D_O = −τ log Σ e^{−d/τ}: ∇_d D_O = p = softmax(−d/τ),
        ∇²_d D_O = −(diag p − ppᵀ)/τ; φ decreasing and convex (φ'' = −φ'), so
        ∇²_d φ = φ'' ppᵀ + (φ''/τ)(diag p − ppᵀ) is PSD. τ = 0: the smallest pair, no curvature
        of the minimum."""
        dist = prediction.distances
        if dist.shape[-1] == 0:
            return prediction.clearance.new_zeros(prediction.clearance.shape), None, None
        k = self.scale * self.offset
        dd = jet.distances.flatten(2, 3)  # (B, N_P, P, d)
        if self.smoothing == 0.0:
            d_o, p = prediction.clearance, None
            d_do = jet.clearance(prediction)
        else:
            logits = dist.flatten(2) * (-1.0 / self.smoothing)
            d_o = -self.smoothing * torch.logsumexp(logits, -1)
            p = torch.softmax(logits, -1)  # (B, N_P, P)
            d_do = (p.unsqueeze(-2) @ dd).squeeze(-2)  # (B, N_P, d)
        dc = d_o.clamp(self.d_min, self.d_max)
        value = k * torch.expm1(self.d_max - dc)
        phi2 = (value + k) * (dc == d_o)  # φ'' = −φ' (zero where D_O is clamped)
        grad = -(phi2.unsqueeze(-2) @ d_do).squeeze(-2)
        if p is None:
            return value, grad, (d_do * phi2.unsqueeze(-1)).transpose(1, 2) @ d_do
        c = phi2 * (1.0 / self.smoothing)
        hess = (d_do * (phi2 - c).unsqueeze(-1)).transpose(1, 2) @ d_do
        flat = dd.flatten(1, 2)  # (B, N_P·P, d)
        return value, grad, torch.baddbmm(hess, (flat * (c.unsqueeze(-1) * p).flatten(1).unsqueeze(-1)).transpose(1, 2),
                                          flat)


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

    @checked()
    def __init__(self, limit_deg: Annotated[float | None, gt(0, "deg/s (or null: the robot's)")] = None,
                 weight: Annotated[float, WEIGHT] = 10.0):
        super().__init__()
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

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """Gauss–Newton of weight·Σ r², r = relu(|θ̇| − θ̇_max): 2·weight·Σ ∂rᵀ∂r (exact where
        every active r is smooth)."""
        if not self.sample_time > 0:
            raise RuntimeError("JointVelocityPenalty: bind() it to a CostContext first")
        vel = self.velocity(prediction)
        r = (vel.abs() - self.limit).clamp_min(0.0)
        if _inactive(r):
            return r.new_zeros(r.shape[:2]), None, None
        value = self.weight * (r * r).sum(-1)
        dth = jet.theta
        d_prev = torch.cat([torch.zeros_like(dth[:, :1]), dth[:, :-1]], 1)
        dr = (dth - d_prev) * (torch.sign(vel) * (r > 0).to(vel.dtype) / self.sample_time).unsqueeze(-1)
        grad = 2 * self.weight * (r.unsqueeze(-1) * dr).flatten(1, 2).sum(1)
        return value, grad, 2 * self.weight * _gram(dr)


class JointLimitPenalty(CostTerm):
    """weight · Σ_i (relu(θ̂_i − upper_i)² + relu(lower_i − θ̂_i)²) per step (B, N_P); rad.

    Args:
        weight: in rad⁻².
        margin: rad kept inside each limit (lower + margin, upper − margin).
        lower, upper: (n,) joint limits in rad; None (default): the robot's, from :meth:`bind`.
    """

    lower: torch.Tensor
    upper: torch.Tensor

    @checked()
    def __init__(self, weight: Annotated[float, WEIGHT] = 1000.0, margin: Annotated[float, ge(0, "rad")] = 0.0,
                 lower: torch.Tensor | None = None, upper: torch.Tensor | None = None):
        super().__init__()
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

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """Gauss–Newton of weight·Σ (relu(θ̂ − upper)² + relu(lower − θ̂)²)."""
        th = prediction.theta
        res = (th - self.upper).clamp_min(0.0) - (self.lower - th).clamp_min(0.0)  # signed violation
        if _inactive(res):
            return res.new_zeros(res.shape[:2]), None, None
        value = self.weight * (res * res).sum(-1)
        grad = 2 * self.weight * (res.unsqueeze(-1) * jet.theta).flatten(1, 2).sum(1)
        dm = jet.theta * (res != 0).to(th.dtype).unsqueeze(-1)
        return value, grad, 2 * self.weight * _gram(dm)


class ClearancePenalty(CostTerm):
    """weight · Σ_{links, obstacles} relu(d_safe − d)² per step (B, N_P); docs/model.md#clearance: D_O ≥ d_safe.

    Args:
        d_safe: required clearance in m (0.05).
        weight: in m⁻².
    """

    @checked()
    def __init__(self, d_safe: Annotated[float, ge(0, "m")] = 0.05, weight: Annotated[float, WEIGHT] = 1.0e4):
        super().__init__()
        self.d_safe, self.weight = float(d_safe), float(weight)

    def forward(self, prediction: Prediction) -> torch.Tensor:
        d = prediction.distances
        if d.shape[-1] == 0:
            return prediction.clearance.new_zeros(prediction.clearance.shape)
        v = (self.d_safe - d).clamp_min(0.0)
        return self.weight * (v * v).flatten(2).sum(-1)

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """Gauss–Newton of weight·Σ relu(d_safe − d)² over every pair."""
        d = prediction.distances
        if d.shape[-1] == 0:
            return prediction.clearance.new_zeros(prediction.clearance.shape), None, None
        v = (self.d_safe - d).clamp_min(0.0)
        if _inactive(v):
            return v.new_zeros(v.shape[:2]), None, None
        value = self.weight * (v * v).flatten(2).sum(-1)
        dd = jet.distances
        grad = -2 * self.weight * (v.unsqueeze(-1) * dd).flatten(1, 3).sum(1)
        dm = dd * (v > 0).to(d.dtype).unsqueeze(-1)
        return value, grad, 2 * self.weight * _gram(dm)


#: the task dimensions of an end-effector pose (position and orientation): an arm with more
#: joints than this is redundant for any pose task
POSE_DIMENSIONS = 6


class PostureCost(CostTerm):
    """weight · Σ_i w_i (θ̂_i − θ_nom,i)² per step (B, N_P); rad. The null-space (posture) term
    of a redundant arm: the tracking task fixes the end effector, not the joints, and without a
    preferred posture the joints drift along the self-motion manifold (an arm of 7 joints on a
    6-dimensional pose task has one such direction; on a position task four). A small weight
    pulls toward ``nominal`` without trading the task: its gradient projected on the task is
    far below the tracking term's slope.

    Args:
        weight: in rad⁻² (1e-3: 1 rad off on one joint costs what 1 mm of tracking error does).
        nominal: (n,) rad, or None: the robot's start posture θ0 (from :meth:`bind`).
        joint_weights: (n,) w_i ≥ 0, or None: 1 for every joint.
        active: ``auto`` (on for an arm with more than ``POSE_DIMENSIONS`` = 6 joints, e.g. the
            Panda; off for the UR5 and the paper's arm), ``true`` or ``false``. An inactive term
            is exactly zero and has no derivatives.
    """

    nominal: torch.Tensor
    joint_weights: torch.Tensor

    @checked()
    def __init__(self, weight: Annotated[float, WEIGHT] = 1.0e-3, nominal: Any = None, joint_weights: Any = None,
                 active: Annotated[bool | str, ACTIVE] = "auto"):
        super().__init__()
        self.weight, self.mode = float(weight), active
        self.active = active is True
        self._nominal = None if nominal is None else self._vector(nominal, "nominal", nonnegative=False)
        self._joint_weights = None if joint_weights is None else self._vector(joint_weights, "joint_weights", True)
        self.register_buffer("nominal", torch.zeros(0, dtype=torch.float64))
        self.register_buffer("joint_weights", torch.zeros(0, dtype=torch.float64))

    @staticmethod
    def _vector(value: Any, name: str, nonnegative: bool) -> torch.Tensor:
        try:
            t = torch.as_tensor([float(x) for x in value], dtype=torch.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}={value!r} is invalid: allowed a list of finite numbers, one per joint") from None
        if not bool(torch.isfinite(t).all()) or (nonnegative and bool((t < 0).any())):
            raise ValueError(f"{name}={value!r} is invalid: allowed finite numbers{' >= 0' if nonnegative else ''}, "
                             "one per joint")
        return t

    def bind(self, context: CostContext) -> None:
        n = context.n_joints
        nominal = self._nominal if self._nominal is not None else context.theta0
        if nominal is None:
            raise ValueError("nominal: not given and the robot has no theta0")
        weights = self._joint_weights if self._joint_weights is not None else torch.ones(n, dtype=torch.float64)
        for name, t in (("nominal", nominal), ("joint_weights", weights)):
            if t.shape != (n,):
                raise ValueError(f"{name}: expected {n} values (one per joint), got {t.shape[0]}")
        self.active = self.mode is True or (self.mode == "auto" and n > POSE_DIMENSIONS)
        self.nominal = nominal.to(device=self.nominal.device, dtype=torch.float64)
        self.joint_weights = weights.to(device=self.joint_weights.device, dtype=torch.float64)

    def _check(self) -> None:
        if self.nominal.numel() == 0:
            raise RuntimeError("PostureCost: bind() it to a CostContext first")

    def forward(self, prediction: Prediction) -> torch.Tensor:
        self._check()
        th = prediction.theta
        if not self.active:
            return th.new_zeros(th.shape[:2])
        r = th - self.nominal.to(th)
        return self.weight * (self.joint_weights.to(th) * r * r).sum(-1)

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """weight·Σ w r², r = θ̂ − θ_nom: gradient 2·weight·Σ w r ∂θ̂, Hessian 2·weight·Σ w ∂θ̂ᵀ∂θ̂
        (exact in θ̂)."""
        self._check()
        th = prediction.theta
        if not self.active:
            return th.new_zeros(th.shape[:2]), None, None
        w = self.joint_weights.to(th)
        r = th - self.nominal.to(th)
        value = self.weight * (w * r * r).sum(-1)
        grad = 2 * self.weight * ((w * r).unsqueeze(-1) * jet.theta).flatten(1, 2).sum(1)
        return value, grad, 2 * self.weight * _gram(jet.theta * w.sqrt().unsqueeze(-1))


class ToolOrientationPenalty(CostTerm):
    """weight · relu(cos α − z(θ̂)ᵀ a)² per step (B, N_P): the tool frame's z axis z (unit, world
    frame) within the cone of half-angle α around the unit direction a. Zero inside the cone
    and on its surface, C¹ everywhere. z comes from the arm's kinematics at the predicted angles
    (bound from the :class:`CostContext`); ∂z/∂θ_j = a_j × z (every joint turns the tool).

    Args:
        direction: a, 3 numbers (normalised here), e.g. [0, 0, -1]: the tool pointing down.
        half_angle_deg: α in degrees, in [0, 180).
        weight: per unit of (cos α − zᵀa)² (dimensionless).
    """

    direction: torch.Tensor
    tool_z: torch.Tensor

    @checked()
    def __init__(self, direction: Any = (0.0, 0.0, -1.0),
                 half_angle_deg: Annotated[float, interval(0, 180, "[0, 180) degrees", lo_open=False)] = 20.0,
                 weight: Annotated[float, WEIGHT] = 10.0):
        super().__init__()
        a = PostureCost._vector(direction, "direction", nonnegative=False)
        if a.shape != (3,) or not float(a.norm()) > 0:
            raise ValueError(f"direction={list(direction)!r} is invalid: allowed 3 numbers, not all zero")
        self.weight, self.half_angle_deg = float(weight), float(half_angle_deg)
        self.cos_half = math.cos(math.radians(half_angle_deg))
        self.register_buffer("direction", a / a.norm())
        self.register_buffer("tool_z", torch.zeros(3, dtype=torch.float64))
        self.kinematics: nn.Module | None = None

    def bind(self, context: CostContext) -> None:
        import copy

        kin = context.kinematics
        if kin is None:
            raise ValueError("the tool orientation needs the robot's kinematics (CostContext.kinematics)")
        self.kinematics = copy.deepcopy(kin)  # a submodule: it follows .to(device) with the cost
        tool_z = kin.description.tool[:3, 2].to(torch.float64)  # the tool's z axis in the last link's frame
        self.tool_z = tool_z.to(device=self.tool_z.device)

    def _axis(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The tool's z axis (B·N_P, 3) and the joint axes (B·N_P, n, 3), world frame."""
        if self.kinematics is None:
            raise RuntimeError("ToolOrientationPenalty: bind() it to a CostContext first")
        f = self.kinematics.frames(theta.reshape(-1, theta.shape[-1]))  # type: ignore[operator]
        z = (f.rotations[:, -1] @ self.tool_z.to(f.rotations)[:, None])[..., 0]
        return z, f.axes

    def forward(self, prediction: Prediction) -> torch.Tensor:
        th = prediction.theta
        z, _ = self._axis(th)
        r = (self.cos_half - z @ self.direction.to(z)).clamp_min(0.0)
        return self.weight * (r * r).view(th.shape[:2])

    def second_order(self, prediction: Prediction, jet: PredictionJet) -> SecondOrder:
        """Gauss–Newton of weight·r², r = relu(cos α − zᵀa): ∂r = −aᵀ Σ_j (a_j × z) ∂θ̂_j;
        gradient 2·weight·r ∂r, Hessian 2·weight·∂rᵀ∂r (the curvature of z(θ) is left out)."""
        th = prediction.theta
        b, n_p, n = th.shape
        z, axes = self._axis(th)
        a = self.direction.to(z)
        r = (self.cos_half - z @ a).clamp_min(0.0).view(b, n_p)
        if _inactive(r):
            return r.new_zeros(b, n_p), None, None
        value = self.weight * r * r
        # ∂(zᵀa)/∂θ_j = (a_j × z)ᵀ a
        dz_a = (torch.linalg.cross(axes, z[:, None].expand_as(axes), dim=-1) @ a).view(b, n_p, n)
        dr = -(dz_a.unsqueeze(-2) @ jet.theta).squeeze(-2) * (r > 0).to(r.dtype).unsqueeze(-1)  # (B, N_P, d)
        grad = 2 * self.weight * (r.unsqueeze(-1) * dr).sum(1)
        return value, grad, 2 * self.weight * _gram(dr)


class MPCCost(nn.Module):
    """The NMPC objective J: the sum of its terms over the horizon (docs/model.md#nmpc).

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

    def second_order(self, prediction: Prediction, jet: PredictionJet
                     ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """(total (B,), breakdown {name: (B, N_P)}, gradient (B, d), Gauss–Newton Hessian
        (B, d, d)) in the decision variables of ``jet`` (:meth:`CostTerm.second_order`)."""
        parts: dict[str, torch.Tensor] = {}
        grad = hess = per_step = None
        for name, term in self.terms.items():
            value, g, h = term.second_order(prediction, jet)  # type: ignore[operator]
            parts[name] = value
            per_step = value if per_step is None else per_step + value
            if g is not None:
                grad = g if grad is None else grad + g
            if h is not None:
                hess = h if hess is None else hess + h
        assert per_step is not None
        b, d = per_step.shape[0], jet.theta.shape[-1]
        grad = per_step.new_zeros(b, d) if grad is None else grad
        hess = per_step.new_zeros(b, d, d) if hess is None else hess
        return per_step.sum(-1), parts, grad, hess


def build_cost(cfg: Mapping[str, Any], context: CostContext) -> MPCCost:
    """The cost of a ``cost`` config: ``terms`` is a dict name → ``{_target_: <CostTerm>, …}``
    (or null, to leave the term out), instantiated in a loop and bound to ``context``. Errors
    name the term's key (``cost.terms.<name>``)."""
    terms_cfg = cfg.get("terms") if hasattr(cfg, "get") else None
    if not terms_cfg:
        raise ConfigError("cost.terms: needs a dict of terms, each {_target_: ..., weight: ...}")
    terms: dict[str, CostTerm] = {}
    for name, term_cfg in terms_cfg.items():
        if term_cfg is None:
            continue
        try:
            term = instantiate(term_cfg, _convert_="all")
            if not isinstance(term, CostTerm):
                raise TypeError(f"{type(term).__name__} is not a CostTerm")
            term.bind(context)
        except Exception as exc:  # Hydra wraps constructor errors; name the key either way
            cause = exc.__cause__ or exc
            raise ConfigError(f"cost.terms.{name}: {cause}") from exc
        terms[name] = term
    return MPCCost(terms)


def paper_cost(context: CostContext, clearance: bool = True) -> MPCCost:
    """The cost of docs/model.md#eq-4 with its default constants, bound to ``context``;
    ``clearance=False`` is the paper-pure cost (for scripts and tests). ``conf/cost/paper.yaml``
    adds the posture term (off for arms of up to 6 joints)."""
    terms: dict[str, CostTerm | None] = {
        "tracking": TrackingCost(),
        "obstacle": ObstacleCost(),
        "joint_velocity": JointVelocityPenalty(),
        "joint_limits": JointLimitPenalty(),
        "clearance": ClearancePenalty() if clearance else None,
    }
    return MPCCost(terms).bind(context)
