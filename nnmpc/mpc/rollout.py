"""Differentiable prediction over the NMPC horizon (SPEC §8, paper eqs. [2]–[3]).

From the measured θ(k), θ(k−1) and the decision inputs u_0 … u_{N_C−1} (voltages for DC motors,
torques for torque-driven arms; the last one held for j ≥ N_C, eq. [3]), a joint prediction model
(any :class:`JointPredictionModel`) gives the predicted angles θ̂(k+1 … k+N_P). All B·N_P
predicted configurations then go through **one** kinematics call (end effector and link capsules)
and one distance call against the forecast obstacle positions. The result is a
:class:`Prediction`, which is everything the cost terms of :mod:`nnmpc.mpc.costs` read.

Shapes (batch-first): B problems, n joints, N_C decision steps, N_P prediction steps, C link
capsules, S spheres, K boxes, M = S + K obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import torch
from torch import nn

from nnmpc.geometry import link_obstacle_distances
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.robot.kinematics import SerialChainKinematics

__all__ = ["HorizonRollout", "MPCProblem", "Obstacles", "Prediction", "hold_plan"]


def _repeat(x: torch.Tensor | None, times: int) -> torch.Tensor | None:
    """Repeat each batch row ``times`` times (problem-major, like ``repeat_interleave``);
    batch dimensions of 1 broadcast and are kept."""
    if x is None or x.shape[0] == 1 or times == 1:
        return x
    return x.repeat_interleave(times, 0)


@dataclass
class Obstacles:
    """Obstacle positions over the horizon, as the controller knows them (SPEC §7, §9).

    Attributes:
        sphere_centers: (B or 1, N_P, S, 3) m, forecast centre of each (moving) sphere at
            k+1 … k+N_P; None for no spheres.
        sphere_radii: (S,) m, or (B, S) per problem (e.g. robots of a campaign with drawn sizes).
        box_centers: (B or 1, K, 3) m, static axis-aligned boxes (measured, not predicted).
        box_half_extents: (K, 3) m (a cube of side s has s/2), or (B, K, 3) per problem.
    """

    sphere_centers: torch.Tensor | None = None
    sphere_radii: torch.Tensor | None = None
    box_centers: torch.Tensor | None = None
    box_half_extents: torch.Tensor | None = None

    @property
    def count(self) -> int:
        """M = S + K."""
        s = 0 if self.sphere_centers is None else self.sphere_centers.shape[2]
        k = 0 if self.box_centers is None else self.box_centers.shape[1]
        return s + k

    @property
    def per_problem_sizes(self) -> tuple[bool, bool]:
        """Whether the sphere radii and the box half extents have a problem dimension."""
        r, h = self.sphere_radii, self.box_half_extents
        return r is not None and r.dim() == 2, h is not None and h.dim() == 3

    def repeat_interleave(self, times: int) -> Obstacles:
        radii_b, half_b = self.per_problem_sizes
        return Obstacles(
            _repeat(self.sphere_centers, times),
            _repeat(self.sphere_radii, times) if radii_b else self.sphere_radii,
            _repeat(self.box_centers, times),
            _repeat(self.box_half_extents, times) if half_b else self.box_half_extents,
        )

    def select(self, index: int | slice) -> Obstacles:
        """Problems ``index`` (batch dimensions of 1 are kept as they are)."""

        def sel(x):
            if x is None or x.shape[0] == 1:
                return x
            return x[index : index + 1] if isinstance(index, int) else x[index]

        radii_b, half_b = self.per_problem_sizes
        return Obstacles(
            sel(self.sphere_centers),
            sel(self.sphere_radii) if radii_b else self.sphere_radii,
            sel(self.box_centers),
            sel(self.box_half_extents) if half_b else self.box_half_extents,
        )

    def to(
        self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> Obstacles:
        def cv(x):
            return None if x is None else x.to(device=device, dtype=dtype)

        return Obstacles(*(cv(getattr(self, f.name)) for f in fields(self)))


@dataclass
class MPCProblem:
    """One NMPC problem per batch row, at sample k.

    Attributes:
        theta: θ(k) (B, n) rad, measured.
        theta_prev: θ(k−1) (B, n) rad, measured.
        desired: (B, N_P, 3) m, the desired EE point at k+1 … k+N_P (path or predicted target).
        obstacles: forecast obstacle positions (:class:`Obstacles`).
        u_prev: u(k−1) (B, n), the input applied over the last period, for models that take it
            (``model.uses_previous_input``); None otherwise.
    """

    theta: torch.Tensor
    theta_prev: torch.Tensor
    desired: torch.Tensor
    obstacles: Obstacles = field(default_factory=Obstacles)
    u_prev: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.theta.shape[0]

    def repeat_interleave(self, times: int) -> MPCProblem:
        """Each problem repeated ``times`` times, problem-major (row b·times + s), e.g. for
        multi-start."""
        return MPCProblem(
            self.theta.repeat_interleave(times, 0),
            self.theta_prev.repeat_interleave(times, 0),
            self.desired
            if self.desired.shape[0] == 1
            else self.desired.repeat_interleave(times, 0),
            self.obstacles.repeat_interleave(times),
            None if self.u_prev is None else self.u_prev.repeat_interleave(times, 0),
        )

    def select(self, index: int | slice) -> MPCProblem:
        """Problem(s) ``index`` as a batch (an int gives a batch of one)."""
        sl = slice(index, index + 1) if isinstance(index, int) else index
        desired = self.desired if self.desired.shape[0] == 1 else self.desired[sl]
        return MPCProblem(
            self.theta[sl], self.theta_prev[sl], desired, self.obstacles.select(index),
            None if self.u_prev is None else self.u_prev[sl],
        )

    def to(
        self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> MPCProblem:
        return MPCProblem(
            self.theta.to(device=device, dtype=dtype),
            self.theta_prev.to(device=device, dtype=dtype),
            self.desired.to(device=device, dtype=dtype),
            self.obstacles.to(dtype, device),
            None if self.u_prev is None else self.u_prev.to(device=device, dtype=dtype),
        )


@dataclass
class Prediction:
    """Everything predicted over the horizon for a batch of plans.

    Attributes:
        theta: θ̂(k+1 … k+N_P) (B, N_P, n) rad.
        theta_now: θ(k) (B, n) rad (the start of the joint-velocity differences).
        inputs: the applied input sequence u (B, N_P, n) (plan held after N_C).
        ee: predicted end-effector positions (B, N_P, 3) m.
        desired: desired points (B, N_P, 3) m.
        distances: signed capsule–obstacle surface distances (B, N_P, C, M) m (spheres first).
        clearance: D_O, the smallest of them per step (B, N_P) m; +inf without obstacles.
    """

    theta: torch.Tensor
    theta_now: torch.Tensor
    inputs: torch.Tensor
    ee: torch.Tensor
    desired: torch.Tensor
    distances: torch.Tensor
    clearance: torch.Tensor

    def detach(self) -> Prediction:
        return Prediction(*(getattr(self, f.name).detach() for f in fields(self)))

    def select(self, index: torch.Tensor) -> Prediction:
        """Rows ``index`` (LongTensor) of every field."""
        return Prediction(*(getattr(self, f.name)[index] for f in fields(self)))


def hold_plan(plan: torch.Tensor, horizon: int) -> torch.Tensor:
    """Input sequence over the horizon: u_0 … u_{N_C−1}, then u_{N_C−1} held (eq. [3]).

    plan (B, N_C, n) → (B, N_P, n); requires 1 ≤ N_C ≤ N_P (SPEC §11)."""
    n_c = plan.shape[1]
    if n_c == horizon:
        return plan
    if not 1 <= n_c <= horizon:
        raise ValueError(f"control horizon N_C={n_c} must be in 1..N_P={horizon}")
    return torch.cat([plan, plan[:, -1:].expand(-1, horizon - n_c, -1)], 1)


class HorizonRollout(nn.Module):
    """θ(k), θ(k−1), plan → :class:`Prediction` (differentiable in the plan).

    Args:
        model: joint prediction model (protocol :class:`JointPredictionModel`).
        kinematics: the arm's kinematics (EE and link capsules, SPEC §2).
        horizon: N_P ≥ 1.
        control_horizon: N_C, 1 ≤ N_C ≤ N_P.
    """

    def __init__(
        self,
        model: JointPredictionModel,
        kinematics: SerialChainKinematics,
        horizon: int = 5,
        control_horizon: int = 2,
    ):
        super().__init__()
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"mpc.horizon: N_P must be an integer >= 1, got {horizon}")
        if int(control_horizon) != control_horizon or not 1 <= control_horizon <= horizon:
            raise ValueError(
                f"mpc.control_horizon: N_C must be in 1..N_P={horizon}, got {control_horizon}"
            )
        if not isinstance(model, JointPredictionModel):
            raise TypeError(f"model must be a JointPredictionModel, got {type(model)}")
        self.model = model
        self.kinematics = kinematics
        self.horizon = int(horizon)
        self.control_horizon = int(control_horizon)
        self.n_joints = kinematics.n_joints

    def forward(self, problem: MPCProblem, plan: torch.Tensor) -> Prediction:
        """Predict the horizon for ``plan`` (B, N_C, n) (already within ±u_max)."""
        B, n_p, n = problem.theta.shape[0], self.horizon, self.n_joints
        if plan.shape != (B, self.control_horizon, n):
            raise ValueError(
                f"plan: expected ({B}, {self.control_horizon}, {n}), got {tuple(plan.shape)}"
            )
        if problem.desired.shape[1:] != (n_p, 3):
            raise ValueError(f"desired: expected (B, {n_p}, 3), got {tuple(problem.desired.shape)}")
        inputs = hold_plan(plan, n_p)
        if self.model.uses_previous_input and problem.u_prev is None:
            raise ValueError("problem.u_prev: the model takes u(k-1); give the last applied input")
        theta = self.model.rollout(problem.theta, problem.theta_prev, inputs, u_prev=problem.u_prev)  # (B, N_P, n)
        q = theta.reshape(B * n_p, n)
        kin = self.kinematics
        frames = kin.frames(q)
        ee = frames.ee.view(B, n_p, 3)
        obs = problem.obstacles
        if obs.count:
            segments = kin.capsule_segments(q, frames)  # (B·N_P, C, 2, 3)
            sph = obs.sphere_centers
            if sph is not None:
                if sph.shape[1] != n_p:
                    raise ValueError(
                        f"sphere_centers: expected (B, {n_p}, S, 3), got {tuple(sph.shape)}"
                    )
                sph = sph.expand(B, -1, -1, -1).reshape(B * n_p, sph.shape[2], 3)
            box = obs.box_centers
            if box is not None and box.shape[0] != 1:
                box = box[:, None].expand(-1, n_p, -1, -1).reshape(B * n_p, box.shape[1], 3)
            radii, half = obs.sphere_radii, obs.box_half_extents
            radii_b, half_b = obs.per_problem_sizes
            if radii_b:
                radii = radii.expand(B, -1).repeat_interleave(n_p, 0)  # type: ignore[union-attr]
            if half_b:
                half = half.expand(B, -1, -1).repeat_interleave(n_p, 0)  # type: ignore[union-attr]
            dist = link_obstacle_distances(segments, kin.capsule_radii, sph, radii, box, half)
            dist = dist.view(B, n_p, dist.shape[1], dist.shape[2])
            clearance = dist.flatten(2).amin(-1)
        else:
            dist = theta.new_zeros(B, n_p, kin.capsule_radii.shape[0], 0)
            clearance = theta.new_full((B, n_p), float("inf"))
        desired = problem.desired.expand(B, -1, -1)
        return Prediction(theta, problem.theta, inputs, ee, desired, dist, clearance)
