"""Differentiable prediction over the NMPC horizon (docs/model.md#nmpc, paper eqs. [2]–[3]).

From the measured θ(k), θ(k−1) and the decision inputs u_0 … u_{N_C−1} (voltages for DC motors,
torques for torque-driven arms; the last one held for j ≥ N_C, eq. [3]), a joint prediction model
(any :class:`JointPredictionModel`) gives the predicted angles θ̂(k+1 … k+N_P). All B·N_P
predicted configurations then go through **one** kinematics call (end effector and link capsules)
and one distance call against the forecast obstacle positions. The result is a
:class:`Prediction`, which is everything the cost terms of :mod:`nnmpc.mpc.costs` read.

:meth:`HorizonRollout.jet` computes the same :class:`Prediction` together with its derivatives
in d decision variables (a :class:`PredictionJet`), in forward mode and without autograd: the
model's tangents (:func:`rollout_tangents`), the geometric Jacobian of the capsule end points and
the end effector (∂p/∂q_j = a_j × (p − o_j) for the joints j that move p's link), and the
distances' derivatives from the closest points (:func:`~nnmpc.geometry.link_obstacle_contacts`).
The cost terms turn it into a gradient and a Gauss–Newton Hessian (:mod:`nnmpc.mpc.costs`).

Shapes (batch-first): B problems, n joints, N_C decision steps, N_P prediction steps, C link
capsules, S spheres, K boxes, M = S + K obstacles, d decision variables.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from nnmpc.geometry import link_obstacle_contacts, link_obstacle_distances
from nnmpc.params import raise_problems
from nnmpc.predictors.base import JointPredictionModel, offset_kwargs
from nnmpc.robot.kinematics import SerialChainKinematics
from nnmpc.runspec import RunSpec

__all__ = [
    "HorizonRollout",
    "MPCProblem",
    "Obstacles",
    "Prediction",
    "PredictionJet",
    "TangentRolloutModel",
    "hold_plan",
    "rollout_tangents",
]


def _repeat(x: torch.Tensor | None, times: int) -> torch.Tensor | None:
    """Repeat each batch row ``times`` times (problem-major, like ``repeat_interleave``);
    batch dimensions of 1 broadcast and are kept."""
    if x is None or x.shape[0] == 1 or times == 1:
        return x
    return x.repeat_interleave(times, 0)


@dataclass
class Obstacles:
    """Obstacle positions over the horizon, as the controller knows them (docs/model.md#object-predictors, #scenarios).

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

    def select(self, index: int | slice | torch.Tensor) -> Obstacles:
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
        output_offset, input_offset: the disturbance offsets d(k) (B, n) that every one-step
            prediction over the horizon carries (offset-free MPC, docs/model.md#disturbance):
            added to the output in target units, or to u(k) and u(k−1) in input units; None: none.
    """

    theta: torch.Tensor
    theta_prev: torch.Tensor
    desired: torch.Tensor
    obstacles: Obstacles = field(default_factory=Obstacles)
    u_prev: torch.Tensor | None = None
    output_offset: torch.Tensor | None = None
    input_offset: torch.Tensor | None = None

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
            *(None if x is None else x.repeat_interleave(times, 0)
              for x in (self.u_prev, self.output_offset, self.input_offset)),
        )

    def select(self, index: int | slice | torch.Tensor) -> MPCProblem:
        """Problem(s) ``index`` as a batch (an int gives a batch of one)."""
        sl = slice(index, index + 1) if isinstance(index, int) else index
        desired = self.desired if self.desired.shape[0] == 1 else self.desired[sl]
        return MPCProblem(
            self.theta[sl], self.theta_prev[sl], desired, self.obstacles.select(index),
            *(None if x is None else x[sl] for x in (self.u_prev, self.output_offset, self.input_offset)),
        )

    def to(
        self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> MPCProblem:
        return MPCProblem(
            self.theta.to(device=device, dtype=dtype),
            self.theta_prev.to(device=device, dtype=dtype),
            self.desired.to(device=device, dtype=dtype),
            self.obstacles.to(dtype, device),
            *(None if x is None else x.to(device=device, dtype=dtype)
              for x in (self.u_prev, self.output_offset, self.input_offset)),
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


@dataclass
class PredictionJet:
    """Derivatives of a :class:`Prediction`'s fields in d decision variables (last dimension).

    Attributes:
        theta: ∂θ̂ (B, N_P, n, d). inputs: ∂u (B or 1, N_P, n, d). ee: ∂ee (B, N_P, 3, d).
        distances: ∂distances (B, N_P, C, M, d).
    (``theta_now`` and ``desired`` are constants.)
    """

    theta: torch.Tensor
    inputs: torch.Tensor
    ee: torch.Tensor
    distances: torch.Tensor

    def clearance(self, prediction: Prediction) -> torch.Tensor:
        """∂D_O (B, N_P, d) of ``prediction``'s clearance: that of its smallest pair (zero
        without obstacles)."""
        b, n_p, d = self.theta.shape[0], self.theta.shape[1], self.theta.shape[-1]
        if prediction.distances.shape[-1] == 0:
            return self.theta.new_zeros(b, n_p, d)
        arg = prediction.distances.flatten(2).argmin(-1)
        return self.distances.flatten(2, 3).gather(2, arg[..., None, None].expand(-1, -1, 1, d)).squeeze(2)


@runtime_checkable
class TangentRolloutModel(Protocol):
    """A joint prediction model with its own forward-mode derivative (e.g.
    :meth:`~nnmpc.predictors.joint_mlp.JointMLPPredictor.rollout_jet`)."""

    def rollout_jet(self, theta: torch.Tensor, theta_prev: torch.Tensor, inputs: torch.Tensor,
                    d_inputs: torch.Tensor, u_prev: torch.Tensor | None = None, offset: torch.Tensor | None = None,
                    input_offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]: ...


def rollout_tangents(model: JointPredictionModel, theta: torch.Tensor, theta_prev: torch.Tensor,
                     inputs: torch.Tensor, d_inputs: torch.Tensor, u_prev: torch.Tensor | None = None,
                     step: float | None = None, output_offset: torch.Tensor | None = None,
                     input_offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """θ̂ (B, N_P, n) = ``model.rollout(...)`` and ∂θ̂ (B, N_P, n, d) along ``d_inputs``
    (B or 1, N_P, n, d), without autograd, with the disturbance offsets (B, n) of the problem
    (None: none; :func:`~nnmpc.predictors.base.offset_kwargs`).

    A :class:`TangentRolloutModel` gives them itself; any other model by central differences,
    all 2d + 1 rollouts in one batched call (the model contract: batches that are multiples of
    B, problem-major), with the step ``step`` along each tangent (default 1e-5 in float64,
    1e-2 in float32; truncation error O(step²))."""
    if isinstance(model, TangentRolloutModel):
        return model.rollout_jet(theta, theta_prev, inputs, d_inputs, u_prev=u_prev,
                                 **offset_kwargs(output_offset, input_offset))
    batch, horizon, n = inputs.shape
    n_dir = d_inputs.shape[-1]
    h = step if step is not None else (1e-5 if inputs.dtype == torch.float64 else 1e-2)
    with torch.no_grad():
        signs = torch.cat([inputs.new_zeros(1), inputs.new_ones(n_dir), -inputs.new_ones(n_dir)])
        eye = torch.eye(n_dir, dtype=inputs.dtype, device=inputs.device)
        dirs = torch.cat([eye.new_zeros(1, n_dir), eye, eye])  # (2d + 1, d)
        pert = torch.einsum("bhnd,sd->bshn", d_inputs.expand(batch, -1, -1, -1), dirs * signs[:, None])
        rows = (inputs.unsqueeze(1) + h * pert).reshape(batch * (2 * n_dir + 1), horizon, n)
        rep = 2 * n_dir + 1
        out = model.rollout(theta.repeat_interleave(rep, 0), theta_prev.repeat_interleave(rep, 0), rows,
                            u_prev=None if u_prev is None else u_prev.repeat_interleave(rep, 0),
                            **offset_kwargs(*(None if x is None else x.repeat_interleave(rep, 0)
                                              for x in (output_offset, input_offset))))
        out = out.view(batch, rep, horizon, n)
        tangent = (out[:, 1 : n_dir + 1] - out[:, n_dir + 1 :]) / (2 * h)  # (B, d, N_P, n)
        return out[:, 0], tangent.permute(0, 2, 3, 1)


def _capsule_links(kinematics: SerialChainKinematics, n_capsules: int) -> torch.Tensor:
    """(C,) long: the (0-based) link each capsule is fixed to."""
    links = kinematics.capsule_links
    if links.shape != (n_capsules,):
        raise ValueError(f"kinematics.capsule_links: expected ({n_capsules},), got {tuple(links.shape)}")
    return links.to(dtype=torch.long).cpu()


def _per_step_sizes(obs: Obstacles, batch: int, horizon: int) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Sphere radii and box half extents for the B·N_P configurations of a rollout: as given when
    shared, repeated over the horizon when they are per problem ((B, S), (B, K, 3))."""
    radii, half = obs.sphere_radii, obs.box_half_extents
    radii_b, half_b = obs.per_problem_sizes
    if radii_b:
        radii = radii.expand(batch, -1).repeat_interleave(horizon, 0)  # type: ignore[union-attr]
    if half_b:
        half = half.expand(batch, -1, -1).repeat_interleave(horizon, 0)  # type: ignore[union-attr]
    return radii, half


def hold_plan(plan: torch.Tensor, horizon: int) -> torch.Tensor:
    """Input sequence over the horizon: u_0 … u_{N_C−1}, then u_{N_C−1} held (eq. [3]).

    plan (B, N_C, n) → (B, N_P, n); requires 1 ≤ N_C ≤ N_P (docs/model.md#gap-horizons)."""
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
        kinematics: the arm's kinematics (EE and link capsules, docs/model.md#frames).
        horizon: N_P ≥ 1.
        control_horizon: N_C, 1 ≤ N_C ≤ N_P.
    """

    def __init__(
        self,
        model: JointPredictionModel,
        kinematics: SerialChainKinematics,
        horizon: int,
        control_horizon: int,
    ):
        super().__init__()
        raise_problems(RunSpec.horizon_problems(horizon, control_horizon))
        if not isinstance(model, JointPredictionModel):
            raise TypeError(f"model must be a JointPredictionModel, got {type(model)}")
        self.model = model
        self.kinematics = kinematics
        self.horizon = int(horizon)
        self.control_horizon = int(control_horizon)
        self.n_joints = kinematics.n_joints
        self._moves_cache: dict[tuple[int, int, torch.dtype, torch.device], torch.Tensor] = {}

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
        theta = self.model.rollout(problem.theta, problem.theta_prev, inputs, u_prev=problem.u_prev,
                                   **offset_kwargs(problem.output_offset, problem.input_offset))  # (B, N_P, n)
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
            radii, half = _per_step_sizes(obs, B, n_p)
            dist = link_obstacle_distances(segments, kin.capsule_radii, sph, radii, box, half)
            dist = dist.view(B, n_p, dist.shape[1], dist.shape[2])
            clearance = dist.flatten(2).amin(-1)
        else:
            dist = theta.new_zeros(B, n_p, kin.capsule_radii.shape[0], 0)
            clearance = theta.new_full((B, n_p), float("inf"))
        desired = problem.desired.expand(B, -1, -1)
        return Prediction(theta, problem.theta, inputs, ee, desired, dist, clearance)

    def _moves(self, n_capsules: int, n_obstacles: int, like: torch.Tensor) -> torch.Tensor:
        """(C·M, n): 1 where joint j moves the link of pair (c, m)'s capsule; cached per C, M,
        dtype and device."""
        key = (n_capsules, n_obstacles, like.dtype, like.device)
        cache = self._moves_cache
        compiling = torch.compiler.is_compiling()  # traced: a graph constant (a cache would be a guard)
        if compiling or key not in cache:
            links = _capsule_links(self.kinematics, n_capsules).repeat_interleave(n_obstacles)
            moves = (torch.arange(self.n_joints)[None, :] <= links[:, None]).to(dtype=like.dtype, device=like.device)
            if compiling:
                return moves
            cache[key] = moves
        return cache[key]

    def jet(self, problem: MPCProblem, plan: torch.Tensor, plan_tangent: torch.Tensor
            ) -> tuple[Prediction, PredictionJet]:
        """The :class:`Prediction` of ``plan`` (B, N_C, n) (as :meth:`forward`, without autograd)
        and its derivatives along ``plan_tangent`` = ∂plan/∂z (B or 1, N_C, n, d)."""
        B, n_p, n = problem.theta.shape[0], self.horizon, self.n_joints
        n_c = self.control_horizon
        if plan.shape != (B, n_c, n):
            raise ValueError(f"plan: expected ({B}, {n_c}, {n}), got {tuple(plan.shape)}")
        if plan_tangent.dim() != 4 or plan_tangent.shape[1:3] != (n_c, n) or plan_tangent.shape[0] not in (1, B):
            raise ValueError(f"plan_tangent: expected (B or 1, {n_c}, {n}, d), got {tuple(plan_tangent.shape)}")
        if problem.desired.shape[1:] != (n_p, 3):
            raise ValueError(f"desired: expected (B, {n_p}, 3), got {tuple(problem.desired.shape)}")
        if self.model.uses_previous_input and problem.u_prev is None:
            raise ValueError("problem.u_prev: the model takes u(k-1); give the last applied input")
        d = plan_tangent.shape[-1]
        with torch.no_grad():
            inputs = hold_plan(plan, n_p)
            d_inputs = plan_tangent if n_c == n_p else torch.cat(
                [plan_tangent, plan_tangent[:, -1:].expand(-1, n_p - n_c, -1, -1)], 1)
            theta, d_theta = rollout_tangents(self.model, problem.theta, problem.theta_prev, inputs, d_inputs,
                                              problem.u_prev, output_offset=problem.output_offset,
                                              input_offset=problem.input_offset)
            q = theta.reshape(B * n_p, n)
            dq = d_theta.reshape(B * n_p, n, d)
            kin = self.kinematics
            frames = kin.frames(q)
            axes, origins = frames.axes, frames.origins  # (B·N_P, n, 3)
            # revolute joints: ∂p/∂q_j = a_j × (p − o_j) for a point p that joint j moves
            jac_ee = torch.linalg.cross(axes, frames.ee.unsqueeze(1) - origins, dim=-1)  # (B·N_P, n, 3)
            ee = frames.ee.view(B, n_p, 3)
            d_ee = (jac_ee.transpose(1, 2) @ dq).view(B, n_p, 3, d)
            obs = problem.obstacles
            if obs.count:
                segments = kin.capsule_segments(q, frames)  # (B·N_P, C, 2, 3)
                sph = obs.sphere_centers
                if sph is not None:
                    if sph.shape[1] != n_p:
                        raise ValueError(f"sphere_centers: expected (B, {n_p}, S, 3), got {tuple(sph.shape)}")
                    sph = sph.expand(B, -1, -1, -1).reshape(B * n_p, sph.shape[2], 3)
                box = obs.box_centers
                if box is not None and box.shape[0] != 1:
                    box = box[:, None].expand(-1, n_p, -1, -1).reshape(B * n_p, box.shape[1], 3)
                radii, half = _per_step_sizes(obs, B, n_p)
                contacts = link_obstacle_contacts(segments, kin.capsule_radii, sph, radii, box, half,
                                                  check_radii=False)
                n_caps, n_obs = contacts.distances.shape[1:]
                # the closest point p on each capsule axis moves with its link (t held: envelope
                # theorem), so ∂d/∂q_j = n·(a_j × (p − o_j)) = a_j·(p × n) − n·(a_j × o_j)
                a = segments[:, :, :1]
                p = a + contacts.t.unsqueeze(-1) * (segments[:, :, 1:] - a)  # (B·N_P, C, M, 3)
                nrm = contacts.normals.reshape(B * n_p, n_caps * n_obs, 3)
                grad_q = torch.linalg.cross(p.reshape(B * n_p, n_caps * n_obs, 3), nrm, dim=-1) @ axes.transpose(1, 2)
                grad_q = torch.baddbmm(grad_q, nrm, torch.linalg.cross(axes, origins, dim=-1).transpose(1, 2),
                                       alpha=-1.0)  # (B·N_P, C·M, n)
                grad_q = grad_q * self._moves(n_caps, n_obs, q)
                d_dist = (grad_q @ dq).view(B, n_p, n_caps, n_obs, d)
                dist = contacts.distances.view(B, n_p, n_caps, n_obs)
                clearance = dist.flatten(2).amin(-1)
            else:
                n_caps = kin.capsule_radii.shape[0]
                dist = theta.new_zeros(B, n_p, n_caps, 0)
                d_dist = theta.new_zeros(B, n_p, n_caps, 0, d)
                clearance = theta.new_full((B, n_p), float("inf"))
            desired = problem.desired.expand(B, -1, -1)
            prediction = Prediction(theta, problem.theta, inputs, ee, desired, dist, clearance)
            return prediction, PredictionJet(d_theta, d_inputs, d_ee, d_dist)
