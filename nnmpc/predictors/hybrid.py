"""Hybrid joint prediction model: the nominal rigid-body dynamics plus a learned residual per joint.

One sample of the prediction (``model=hybrid``, issue 20):

    (q⁺, q̇⁺) = Φ_T(q, q̇, u + v)       the nominal arm from its URDF (eq. [12], docs/model.md#plant: M, C, G,
                                           armature, friction, actuator), ``substeps`` Lawson RK4 steps
    δ_i = w_i φ_i(z) + d_i                 the residual of joint i (rad), z = (θ, θ̇, u) ∈ R^{3n}
    θ̂⁺ = q⁺ + δ / 2,    θ̇⁺ = q̇⁺ + δ / T  (δ read as a constant extra acceleration δ/T² over T)

with φ_i(z) = [tanh(W1_i s(z) + b1_i), 1] ∈ R^{h+1} (s: a fixed scaling by the joint ranges,
velocity limits and input bounds), d the disturbance estimate's output offset and v its input
offset (added to u(k) and u(k−1); None: 0). Inputs are not clipped (the solvers keep them within
±u_max; the plant clips). The
hidden layer is fixed (random features drawn from ``seed``); the output layer w (n_instances, n,
h+1) starts at zero, so that before any learning the hybrid *is* the nominal model.

Why δ/T² and not 2δ/T²: the velocity estimate below shoots through the same hybrid step, so a
constant extra acceleration α also shifts the estimated θ̇(k) by αT/2; over one sample the
prediction then moves by αT² in all (½αT² from the step, ½αT² through the velocity). With
α = δ/T² the one-step prediction moves by δ: a constant unmodelled acceleration Δa leaves a
one-step error ΔaT², the residual (or the output-residual disturbance estimate) that explains it is
δ = ΔaT², and the horizon then carries exactly Δa. For adaptation the prediction is affine in w
with the features held at the a-priori velocity estimate: :meth:`output` is
θ̂(w) = θ̂(w(k−1)) + (w − w(k−1)) φ, whose gradient in w_i is −Γ_i φ_i (the Lyapunov law of
docs/model.md#adaptation, applied as to the joint MLPs' output layers).

The state. The NMPC gives θ(k), θ(k−1) and u(k−1); the velocity θ̇(k) is not measured. It is
estimated by shooting: θ̇(k−1) is the velocity for which one hybrid step from θ(k−1) under u(k−1)
lands on θ(k) (Newton's method on the n × n Jacobian ∂θ̂⁺/∂θ̇, from the finite-difference start
(θ(k) − θ(k−1))/T), and θ̇(k) is that step's end velocity. On the nominal plant this recovers the
true θ̇(k) to the integration error of the model's RK4 against the plant's (``benchmarks/
arm_models.py --hybrid`` measures it against the backward difference). Over the horizon the model
carries its own θ̇. Estimates are cached per (row, weights, offsets), so the many rollouts of one
solve shoot once.

Derivatives. :meth:`rollout_jet` (the ``pgn`` solver's forward-mode tangents) propagates the
tangents of (q, q̇) through every RK4 stage with pinocchio's analytic derivatives of the
articulated-body algorithm (``computeABADerivatives``: ∂q̈/∂q, ∂q̈/∂q̇ and M⁻¹), and through the
residual with tanh' = 1 − tanh². Values and derivatives are computed in float64 numpy on the CPU
(tensors of another device are copied), one pinocchio call per row and RK4 stage (the nominal
model is shared by every row); :meth:`rollout` is differentiable in the inputs through the same
tangents (an autograd function).

Batches: B rows, or r·I rows problem-major for I instances (rows b·r … b·r + r − 1 use instance
b), as the joint MLPs. Units: θ rad, θ̇ rad/s, u in the actuator's unit, T s.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch
from torch import nn

from nnmpc.params import raise_problems
from nnmpc.predictors.base import InputResponse, OffsetModel
from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.backends.pinocchio_backend import build_pinocchio_model
from nnmpc.runspec import RunSpec

__all__ = ["HybridPredictor"]

_CACHE_ROWS = 65536
RESIDUAL_INPUTS = ("state_input", "state")


class HybridPredictor(OffsetModel):
    """Nominal RK4 of the arm plus a per-joint residual MLP with adaptable output layers.

    Args:
        robot: the nominal arm (its URDF dynamics, friction and actuator; a deep copy is kept).
        sample_time: T in s.
        hidden: h, tanh units of each joint's residual net.
        substeps: RK4 steps per sample in the nominal prediction (≥ 1).
        n_instances: independent output layers (B robots); 1 broadcasts.
        seed: RNG seed of the fixed hidden layer.
        velocity_iterations: Newton iterations of the velocity shooting (≥ 1).
        velocity_scale: θ̇ in the residual's inputs is divided by this fraction of the URDF
            velocity limits.
        residual_inputs: ``"state_input"``: the residual nets read z = (θ, θ̇, u); ``"state"``:
            (θ, θ̇) only, so that adapting them never changes the model's input gain ∂θ̂/∂u, which
            stays the URDF's (the solver's Newton steps keep their nominal curvature).
        damping_rate: factor on Λ, the damping rate the Lawson RK4 integrates exactly (0: the
            kinematic part only; 1: the joints' b + D_v over M(θ0) + armature).
        dtype: dtype of the parameters (the computation is float64).

    Parameters: ``w_out`` (n_instances, n, h+1), zero at construction. Buffers: ``W1`` (n, h, 3n),
    ``b1`` (n, h), ``in_offset``, ``in_scale`` (3n,).
    """

    W1: torch.Tensor
    b1: torch.Tensor
    in_offset: torch.Tensor
    in_scale: torch.Tensor

    #: Newton steps of the input-offset estimate (:mod:`nnmpc.estimation.input_offset`)
    newton_iterations = 3

    def __init__(self, robot: ActuatedArm, sample_time: float, hidden: int = 16, substeps: int = 1,
                 n_instances: int = 1, seed: int = 0, velocity_iterations: int = 3, velocity_scale: float = 0.5,
                 damping_rate: float = 1.0, residual_inputs: str = "state_input", dtype: torch.dtype = torch.float64):
        super().__init__()
        raise_problems(RunSpec.sample_time_problems(sample_time, "model."))
        if residual_inputs not in RESIDUAL_INPUTS:
            raise ValueError(f"model.residual_inputs={residual_inputs!r} is invalid: allowed one of "
                             f"{list(RESIDUAL_INPUTS)}")
        for key, value in (("hidden", hidden), ("substeps", substeps), ("n_instances", n_instances),
                           ("velocity_iterations", velocity_iterations)):
            if int(value) != value or value < 1:
                raise ValueError(f"model.{key}: must be an integer >= 1, got {value!r}")
        if not (math.isfinite(velocity_scale) and velocity_scale > 0):
            raise ValueError(f"model.velocity_scale: must be > 0, got {velocity_scale!r}")
        import pinocchio as pin

        self._pin = pin
        self.robot = copy.deepcopy(robot).to(dtype=torch.float64)
        self.n_joints = n = robot.n_joints
        self.hidden = h = int(hidden)
        self.sample_time = float(sample_time)
        self.substeps = int(substeps)
        self.velocity_iterations = int(velocity_iterations)
        a, f = self.robot.actuator, self.robot.friction
        self._pin_model = build_pinocchio_model(self.robot)
        if a.gravity_compensation:  # the robot cancels G of its nominal masses: the nominal model has none
            self._pin_model.gravity = pin.Motion(np.zeros(6))
        self._pin_data = self._pin_model.createData()

        def np64(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy().astype(np.float64).copy()

        self._gain = np64(a.input_gain)
        self._linear = np64(a.damping) + np64(f.viscous)
        self._coulomb = np64(f.coulomb)
        self._smoothing = float(f.smoothing)
        self._has_coulomb = bool(np.any(self._coulomb != 0))
        self._lawson = self._integrating_factors(float(damping_rate))
        desc = self.robot.description
        lo, hi = desc.lower.double(), desc.upper.double()
        vel = desc.velocity_limits.double()
        vel = torch.where(torch.isfinite(vel), vel, torch.full_like(vel, 2.0)) * float(velocity_scale)
        umax = self.robot.u_max.double()
        offset = torch.cat([0.5 * (lo + hi), torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)])
        scale = torch.cat([(0.5 * (hi - lo)).clamp_min(1e-3), vel.clamp_min(1e-3), umax.clamp_min(1e-9)])
        g = torch.Generator().manual_seed(int(seed))
        n_in = 3 * n
        self.register_buffer("W1", ((torch.rand(n, h, n_in, generator=g, dtype=torch.float64) * 2 - 1)
                                    * (3.0 / n_in) ** 0.5).to(dtype))
        if residual_inputs == "state":  # the residual does not see u: the input gain stays the URDF's
            self.W1[..., 2 * n:] = 0.0
        self.register_buffer("b1", (torch.rand(n, h, generator=g, dtype=torch.float64) * 2 - 1).to(dtype))
        self.register_buffer("in_offset", offset.to(dtype))
        self.register_buffer("in_scale", scale.to(dtype))
        self.w_out = nn.Parameter(torch.zeros(int(n_instances), n, h + 1, dtype=dtype))
        self._velocity_cache: dict[bytes, np.ndarray] = {}
        self._cache_key: tuple[Any, ...] | None = None

    def _integrating_factors(self, damping_rate: float) -> tuple[np.ndarray, ...]:
        """(Λ, e^{−Λh/2}, e^{−Λh}, P_{h/2}, P_h) (n, n) of the Lawson RK4 (h = T / substeps), with
        P_t = ∫₀ᵗ e^{−Λs} ds (how far a velocity carries in t under the damping), Λ =
        ``damping_rate`` (M(θ0) + diag(J))⁻¹ diag(b + D_v)."""
        from scipy.linalg import expm

        n = self.n_joints
        theta0 = torch.tensor(self.robot.run_defaults.get("theta0", [0.0] * n), dtype=torch.float64)[None]
        inertia = (self.robot.dynamics.mass_matrix(theta0, self.robot.link_masses[None])[0]
                   + torch.diag(self.robot.actuator.armature.double())).numpy()
        lam = damping_rate * np.linalg.solve(inertia, np.diag(self._linear))
        h = self.sample_time / self.substeps
        factors = []
        for t in (0.5 * h, h):
            block = np.zeros((2 * n, 2 * n))
            block[:n, :n], block[:n, n:] = -lam * t, np.eye(n) * t
            ex = expm(block)  # [[e^{−Λt}, P_t], [0, I]]
            factors.append((ex[:n, :n], ex[:n, n:]))
        (e1, p1), (e2, p2) = factors
        return lam, e1, e2, p1, p2

    # ------------------------------------------------------------------ contract
    @property
    def uses_previous_input(self) -> bool:
        """True: the velocity shooting needs u(k−1)."""
        return True

    @property
    def n_instances(self) -> int:
        return self.w_out.shape[0]

    def adaptable_parameters(self) -> list[nn.Parameter]:
        """The residual's output layers ``[w_out]`` (n_instances, n, h+1)."""
        return [self.w_out]

    def expand(self, n_instances: int) -> HybridPredictor:
        """A copy with ``n_instances`` output layers, each a copy of this model's (which has 1 or
        already ``n_instances``)."""
        if self.n_instances not in (1, n_instances):
            raise ValueError(f"cannot expand a model with {self.n_instances} instances to {n_instances}")
        new = copy.deepcopy(self)
        new._velocity_cache = {}
        with torch.no_grad():
            new.w_out = nn.Parameter(self.w_out.detach().expand(n_instances, -1, -1).clone())
        return new

    def __deepcopy__(self, memo: dict[int, Any]) -> HybridPredictor:
        cls = self.__class__
        new = cls.__new__(cls)
        memo[id(self)] = new
        for k, v in self.__dict__.items():
            if k in ("_pin_model", "_pin_data", "_pin"):
                object.__setattr__(new, k, v)  # replaced below (pinocchio objects copy themselves)
            elif k == "_velocity_cache":
                object.__setattr__(new, k, {})
            else:
                object.__setattr__(new, k, copy.deepcopy(v, memo))
        if self.__dict__.get("_pin_model") is not None:
            object.__setattr__(new, "_pin_model", self._pin_model.copy())
            object.__setattr__(new, "_pin_data", new._pin_model.createData())
        return new

    # ------------------------------------------------------------------ rows and offsets
    def _check(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
               u_prev: torch.Tensor | None) -> None:
        n = self.n_joints
        if theta.dim() != 2 or theta.shape[-1] != n:
            raise ValueError(f"theta must be (B, {n}), got {tuple(theta.shape)}")
        if theta_prev.shape != theta.shape:
            raise ValueError(f"theta_prev must match theta {tuple(theta.shape)}, got {tuple(theta_prev.shape)}")
        if u.shape[0] != theta.shape[0] or u.shape[-1] != n:
            raise ValueError(f"u batch/joints must match theta, got {tuple(u.shape)}")
        if u_prev is None:
            raise ValueError(f"the hybrid model estimates θ̇ from u(k−1): pass u_prev, shape (B, {n})")
        if u_prev.shape != theta.shape:
            raise ValueError(f"u_prev must be (B, n) = {tuple(theta.shape)}, got {tuple(u_prev.shape)}")
        inst = self.n_instances
        if inst != 1 and theta.shape[0] % inst != 0:
            raise ValueError(f"batch size {theta.shape[0]} is not a multiple of n_instances={inst}")

    def _rows(self, x: torch.Tensor | None, batch: int, name: str) -> np.ndarray | None:
        """(batch, …) float64 numpy of a per-instance tensor (rows 1, batch, or dividing batch,
        problem-major)."""
        if x is None:
            return None
        if x.shape[0] not in (1, batch):
            if batch % x.shape[0] != 0:
                raise ValueError(f"{name} has {x.shape[0]} rows; batch size {batch} is not a multiple of it")
            x = x.repeat_interleave(batch // x.shape[0], 0)
        arr = x.detach().cpu().numpy().astype(np.float64)
        return np.broadcast_to(arr, (batch, *arr.shape[1:]))

    def _offsets(self, batch: int, offset: torch.Tensor | None, input_offset: torch.Tensor | None
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
        n = self.n_joints
        d, v = offset, input_offset
        for name, x in (("offset", d), ("input_offset", v)):
            if x is not None and (x.dim() != 2 or x.shape[-1] != n):
                raise ValueError(f"{name} must be (B, {n}), got {tuple(x.shape)}")
        return self._rows(d, batch, "offset"), self._rows(v, batch, "input_offset")

    def _weights(self, batch: int) -> np.ndarray:
        """Output layers (batch, n, h+1) float64 for the rows."""
        w = self._rows(self.w_out, batch, "w_out")
        assert w is not None
        return w

    # ------------------------------------------------------------------ the nominal arm
    def _torque(self, v: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint torque k u − b q̇ − D(q̇) (R, n) and its q̇-slope ((n,) or (R, n)) (docs/model.md#friction, [8])."""
        tau = self._gain * u - self._linear * v
        if not self._has_coulomb:
            return tau, -self._linear
        t = np.tanh(v / self._smoothing)
        return tau - self._coulomb * t, -self._linear - self._coulomb * (1.0 - t * t) / self._smoothing

    def _acceleration(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, jet: bool
                      ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """q̈ (R, n) of the nominal arm and, with ``jet``, ∂q̈/∂q, ∂q̈/∂q̇, ∂q̈/∂u (R, n, n)."""
        pin, model, data = self._pin, self._pin_model, self._pin_data
        tau, slope = self._torque(v, u)
        rows, n = q.shape
        acc = np.empty((rows, n))
        if not jet:
            aba = pin.aba
            for r in range(rows):
                acc[r] = aba(model, data, q[r], v[r], tau[r])
            return acc, None, None, None
        dq, dv, minv = np.empty((rows, n, n)), np.empty((rows, n, n)), np.empty((rows, n, n))
        derivatives = pin.computeABADerivatives
        for r in range(rows):
            dq[r], dv[r], minv[r] = derivatives(model, data, q[r], v[r], tau[r])
            acc[r] = data.ddq
        # τ depends on q̇ (damping, friction) and u (gain): the chain rule through M⁻¹
        slope = slope[..., None, :] if slope.ndim == 2 else slope
        return acc, dq, dv + minv * slope, minv * self._gain

    def _nominal(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, tq: np.ndarray | None = None,
                 tv: np.ndarray | None = None, tu: np.ndarray | None = None):
        """``substeps`` steps over T of the nominal arm from (q, q̇) (R, n) under u (R, n) held, by
        Lawson's integrating-factor RK4 (classical RK4 applied to e^{−tL} y, y = (q, q̇), with the
        linear part L = [[0, I], [0, −Λ]], Λ = (M(θ0) + diag(J))⁻¹ diag(b + D_v) the damping rate
        at the robot's θ0, a constant n × n matrix: the wrist joints' damping over their small
        inertia is stiff at T = 0.1 s, and L is integrated exactly; any fixed Λ gives a consistent
        4th-order method). With tangents tq, tv, tu (R, n, d) also their images. Returns
        (q⁺, q̇⁺, tq⁺, tv⁺)."""
        jet = tq is not None
        h = self.sample_time / self.substeps
        lam, e1, e2, p1, p2 = self._lawson

        def mv(m: np.ndarray, x: np.ndarray) -> np.ndarray:  # m x for rows x (R, n)
            return x @ m.T

        def k(qs, vs, tqs, tvs):  # N(y) = q̈ + Λ q̇ (and its tangent)
            acc, a_q, a_v, a_u = self._acceleration(qs, vs, u, jet)
            if not jet:
                return acc + mv(lam, vs), None
            assert a_q is not None and a_v is not None and a_u is not None and tu is not None
            return acc + mv(lam, vs), a_q @ tqs + (a_v + lam) @ tvs + a_u @ tu

        for _ in range(self.substeps):
            k1, t1 = k(q, v, tq, tv)
            w2 = v + 0.5 * h * k1
            if jet:
                assert tq is not None and tv is not None and t1 is not None
                tw2 = tv + 0.5 * h * t1
                k2, t2 = k(q + mv(p1, w2), mv(e1, w2), tq + p1 @ tw2, e1 @ tw2)
                assert t2 is not None
                k3, t3 = k(q + mv(p1, v), mv(e1, v) + 0.5 * h * k2, tq + p1 @ tv, e1 @ tv + 0.5 * h * t2)
                assert t3 is not None
                k4, t4 = k(q + mv(p2, v) + h * mv(p1, k3), mv(e2, v) + h * mv(e1, k3),
                           tq + p2 @ tv + h * (p1 @ t3), e2 @ tv + h * (e1 @ t3))
                assert t4 is not None
                tq = tq + p2 @ tv + (h / 6.0) * (p2 @ t1 + 2.0 * (p1 @ (t2 + t3)))
                tv = e2 @ tv + (h / 6.0) * (e2 @ t1 + 2.0 * (e1 @ (t2 + t3)) + t4)
            else:
                k2, _ = k(q + mv(p1, w2), mv(e1, w2), None, None)
                k3, _ = k(q + mv(p1, v), mv(e1, v) + 0.5 * h * k2, None, None)
                k4, _ = k(q + mv(p2, v) + h * mv(p1, k3), mv(e2, v) + h * mv(e1, k3), None, None)
            q, v = (q + mv(p2, v) + (h / 6.0) * (mv(p2, k1) + 2.0 * mv(p1, k2 + k3)),
                    mv(e2, v) + (h / 6.0) * (mv(e2, k1) + 2.0 * mv(e1, k2 + k3) + k4))
        return q, v, tq, tv

    # ------------------------------------------------------------------ the residual
    def _residual(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, w: np.ndarray, jet: bool
                  ) -> tuple[np.ndarray, np.ndarray | None]:
        """δ = w φ(z) (R, n) rad and, with ``jet``, ∂δ/∂z (R, n, 3n), z = (q, q̇, u)."""
        h = self.hidden
        if not np.any(w):
            return np.zeros_like(q), (np.zeros((*q.shape, 3 * q.shape[1])) if jet else None)
        w1 = self.W1.detach().cpu().numpy().astype(np.float64) / self.in_scale.detach().cpu().numpy()
        b1 = self.b1.detach().cpu().numpy().astype(np.float64) - w1 @ self.in_offset.detach().cpu().numpy()
        z = np.concatenate([q, v, u], -1)  # (R, 3n)
        act = np.tanh(np.einsum("rz,ihz->rih", z, w1) + b1)  # (R, n, h)
        delta = (act * w[..., :h]).sum(-1) + w[..., h]
        if not jet:
            return delta, None
        return delta, np.einsum("rih,ihz->riz", (1.0 - act * act) * w[..., :h], w1)

    def _step(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, w: np.ndarray, d: np.ndarray | None,
              tq: np.ndarray | None = None, tv: np.ndarray | None = None, tu: np.ndarray | None = None):
        """One hybrid sample from (q, q̇) under u (R, n) (the module docstring's equations), with
        tangents as :meth:`_nominal`. Returns (θ̂⁺, θ̇⁺, tq⁺, tv⁺)."""
        jet = tq is not None
        qn, vn, tqn, tvn = self._nominal(q, v, u, tq, tv, tu)
        delta, g = self._residual(q, v, u, w, jet)
        if d is not None:
            delta = delta + d
        c = 1.0 / self.sample_time
        if not jet:
            return qn + 0.5 * delta, vn + c * delta, None, None
        assert g is not None and tq is not None and tv is not None and tu is not None and tqn is not None
        n = self.n_joints
        td = g[..., :n] @ tq + g[..., n:2 * n] @ tv + g[..., 2 * n:] @ tu
        return qn + 0.5 * delta, vn + c * delta, tqn + 0.5 * td, tvn + c * td

    # ------------------------------------------------------------------ the velocity estimate
    def _shoot(self, theta: np.ndarray, theta_prev: np.ndarray, u_prev: np.ndarray, w: np.ndarray,
               d: np.ndarray | None, with_input_tangent: bool = False):
        """θ̇(k) (R, n) by shooting over [k−1, k] (module docstring); with ``with_input_tangent``
        also ∂θ̇(k)/∂u(k−1) (R, n, n) through the shooting (implicit function theorem)."""
        rows, n = theta.shape
        eye = np.broadcast_to(np.eye(n), (rows, n, n))
        zero = np.zeros((rows, n, n))
        v0 = (theta - theta_prev) / self.sample_time
        for _ in range(self.velocity_iterations):
            q1, _, jq, _ = self._step(theta_prev, v0, u_prev, w, d, zero, eye, zero)
            assert jq is not None
            step = np.linalg.solve(jq, (theta - q1)[..., None])[..., 0]
            v0 = v0 + np.where(np.isfinite(step), step, 0.0)
        if not with_input_tangent:
            return self._step(theta_prev, v0, u_prev, w, d)[1], None
        tangent = np.concatenate([eye, zero], -1), np.concatenate([zero, eye], -1)
        _, v1, jq, jv = self._step(theta_prev, v0, u_prev, w, d, np.zeros((rows, n, 2 * n)), *tangent)
        assert jq is not None and jv is not None
        # q1(v0, u) = θ(k) fixed: dv0/du = −(∂q1/∂v0)⁻¹ ∂q1/∂u, so dv1/du = ∂v1/∂u + ∂v1/∂v0 dv0/du
        dv0 = -np.linalg.solve(jq[..., :n], jq[..., n:])
        return v1, jv[..., n:] + jv[..., :n] @ dv0

    def _velocity(self, theta: np.ndarray, theta_prev: np.ndarray, u_prev: np.ndarray, w: np.ndarray,
                  d: np.ndarray | None) -> np.ndarray:
        """θ̇(k) (R, n), cached per row (θ(k), θ(k−1), u(k−1), weights, offset)."""
        key = (self.w_out._version, self.w_out.data_ptr())
        if key != self._cache_key or len(self._velocity_cache) > _CACHE_ROWS:
            self._velocity_cache, self._cache_key = {}, key
        rows = theta.shape[0]
        parts = [theta, theta_prev, u_prev, w.reshape(rows, -1)] + ([] if d is None else [d])
        stacked = np.ascontiguousarray(np.concatenate(parts, -1))
        keys = [stacked[r].tobytes() for r in range(rows)]
        cache = self._velocity_cache
        missing = [r for r in range(rows) if keys[r] not in cache]
        if missing:
            first: dict[bytes, int] = {}
            for r in missing:
                first.setdefault(keys[r], r)
            idx = np.array(list(first.values()))
            vel, _ = self._shoot(theta[idx], theta_prev[idx], u_prev[idx], w[idx], None if d is None else d[idx])
            for j, r in enumerate(idx):
                cache[keys[r]] = vel[j]
        return np.stack([cache[k] for k in keys])

    def velocity(self, theta: torch.Tensor, theta_prev: torch.Tensor, u_prev: torch.Tensor,
                 offset: torch.Tensor | None = None, input_offset: torch.Tensor | None = None) -> torch.Tensor:
        """The estimate θ̇(k) (B, n) rad/s from θ(k), θ(k−1) (B, n) rad and u(k−1) (B, n), with the
        offsets (B, n) given (None: none)."""
        self._check(theta, theta_prev, theta, u_prev)
        b = theta.shape[0]
        d, v_off = self._offsets(b, offset, input_offset)
        up = self._np(u_prev) if v_off is None else self._np(u_prev) + v_off
        vel = self._velocity(self._np(theta), self._np(theta_prev), up, self._weights(b), d)
        return torch.from_numpy(vel).to(dtype=theta.dtype, device=theta.device)

    @staticmethod
    def _np(x: torch.Tensor) -> np.ndarray:
        return x.detach().cpu().numpy().astype(np.float64)

    # ------------------------------------------------------------------ predictions
    def _prepare(self, theta, theta_prev, u_prev, offset, input_offset, raw: bool = False):
        b = theta.shape[0]
        d, v_off = (None, None) if raw else self._offsets(b, offset, input_offset)
        w = self._weights(b)
        up = self._np(u_prev) if v_off is None else self._np(u_prev) + v_off
        vel = self._velocity(self._np(theta), self._np(theta_prev), up, w, d)
        return self._np(theta), vel, w, d, v_off

    def step(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
             u_prev: torch.Tensor | None = None, offset: torch.Tensor | None = None,
             input_offset: torch.Tensor | None = None) -> torch.Tensor:
        """θ̂(k+1) (B, n) rad from θ(k), θ(k−1) (B, n) rad, u(k) and u(k−1) (B, n); ``offset``,
        ``input_offset`` (B, n) as :class:`~nnmpc.predictors.base.OffsetModel` (None: none)."""
        return self.rollout(theta, theta_prev, u.unsqueeze(1), u_prev, offset, input_offset)[:, 0]

    def rollout(self, theta: torch.Tensor, theta_prev: torch.Tensor, inputs: torch.Tensor,
                u_prev: torch.Tensor | None = None, offset: torch.Tensor | None = None,
                input_offset: torch.Tensor | None = None) -> torch.Tensor:
        """θ̂(k+1 … k+H) (B, H, n) rad for inputs u(k … k+H−1) (B, H, n), carrying the model's own
        θ̇ from the shooting estimate; differentiable in ``inputs`` (by :meth:`rollout_jet`)."""
        if inputs.dim() != 3:
            raise ValueError(f"inputs must be (B, H, n), got {tuple(inputs.shape)}")
        self._check(theta, theta_prev, inputs[:, 0] if inputs.shape[1] else theta, u_prev)
        assert u_prev is not None
        if torch.is_grad_enabled() and inputs.requires_grad:
            return _HybridRollout.apply(self, theta, theta_prev, inputs, u_prev, offset, input_offset)
        q, v, w, d, v_off = self._prepare(theta, theta_prev, u_prev, offset, input_offset)
        u_all = self._np(inputs) if v_off is None else self._np(inputs) + v_off[:, None]
        outs = []
        with np.errstate(over="ignore", invalid="ignore"):  # wild plans may diverge: non-finite rows are refused
            for j in range(inputs.shape[1]):
                q, v, _, _ = self._step(q, v, u_all[:, j], w, d)
                outs.append(q)
        out = np.stack(outs, 1) if outs else np.zeros((theta.shape[0], 0, self.n_joints))
        return torch.from_numpy(out).to(dtype=inputs.dtype, device=inputs.device)

    def rollout_jet(self, theta: torch.Tensor, theta_prev: torch.Tensor, inputs: torch.Tensor,
                    d_inputs: torch.Tensor, u_prev: torch.Tensor | None = None, offset: torch.Tensor | None = None,
                    input_offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`rollout` (B, H, n) and its derivative (B, H, n, d) along ``d_inputs`` (B or 1, H,
        n, d), in forward mode (module docstring); θ(k), θ(k−1), u(k−1) and the offsets are
        constants."""
        if inputs.dim() != 3 or d_inputs.dim() != 4 or d_inputs.shape[1:3] != inputs.shape[1:]:
            raise ValueError(f"inputs (B, H, n) and d_inputs (B|1, H, n, d) expected, got "
                             f"{tuple(inputs.shape)} and {tuple(d_inputs.shape)}")
        self._check(theta, theta_prev, inputs[:, 0] if inputs.shape[1] else theta, u_prev)
        rows, horizon, n = inputs.shape
        n_dir = d_inputs.shape[-1]
        q, v, w, d, v_off = self._prepare(theta, theta_prev, u_prev, offset, input_offset)
        u_all = self._np(inputs) if v_off is None else self._np(inputs) + v_off[:, None]
        du_all = np.broadcast_to(self._np(d_inputs), (rows, horizon, n, n_dir))
        tq, tv = np.zeros((rows, n, n_dir)), np.zeros((rows, n, n_dir))
        outs, touts = [], []
        with np.errstate(over="ignore", invalid="ignore"):  # wild plans may diverge: non-finite rows are refused
            for j in range(horizon):
                q, v, tq, tv = self._step(q, v, u_all[:, j], w, d, tq, tv, du_all[:, j])
                outs.append(q)
                touts.append(tq)
        if not outs:
            return theta.new_zeros(rows, 0, n), theta.new_zeros(rows, 0, n, n_dir)
        dt, dev = inputs.dtype, inputs.device
        return (torch.from_numpy(np.stack(outs, 1)).to(device=dev, dtype=dt),
                torch.from_numpy(np.stack(touts, 1)).to(device=dev, dtype=dt))

    def predict_from_state(self, theta: torch.Tensor, theta_dot: torch.Tensor, inputs: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor]:
        """θ̂ and θ̇ (B, H, n) over the horizon from a known state θ(k), θ̇(k) (B, n) rad, rad/s
        under inputs (B, H, n) (no velocity estimate, no offsets; the residual with the weights in
        force)."""
        if inputs.dim() != 3 or theta.shape != theta_dot.shape or inputs.shape[0] != theta.shape[0]:
            raise ValueError(f"theta, theta_dot (B, n) and inputs (B, H, n) expected, got {tuple(theta.shape)}, "
                             f"{tuple(theta_dot.shape)}, {tuple(inputs.shape)}")
        q, v, w = self._np(theta), self._np(theta_dot), self._weights(theta.shape[0])
        u_all = self._np(inputs)
        qs, vs = [], []
        for j in range(inputs.shape[1]):
            q, v, _, _ = self._step(q, v, u_all[:, j], w, None)
            qs.append(q)
            vs.append(v)
        dt, dev = inputs.dtype, inputs.device
        return (torch.from_numpy(np.stack(qs, 1)).to(device=dev, dtype=dt),
                torch.from_numpy(np.stack(vs, 1)).to(device=dev, dtype=dt))

    # ------------------------------------------------------------------ adaptation and offsets
    def features(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
                 u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """φ (B, n, h+1) of the residual at z = (θ(k), θ̇(k), u(k)), θ̇(k) the shooting estimate
        without offsets (what adaptation sees), a 1 appended."""
        self._check(theta, theta_prev, u, u_prev)
        assert u_prev is not None
        vel = torch.from_numpy(self._velocity(self._np(theta), self._np(theta_prev), self._np(u_prev),
                                              self._weights(theta.shape[0]), None)).to(theta)
        z = (torch.cat([theta, vel, u], -1) - self.in_offset) / self.in_scale
        act = torch.tanh(torch.einsum("rz,ihz->rih", z, self.W1) + self.b1)
        return torch.cat([act, torch.ones_like(act[..., :1])], -1)

    def output(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
               u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """The raw one-step prediction θ̂(k+1) (B, n) rad without offsets, as an affine function
        of the output layers at the features of the a-priori velocity estimate:
        θ̂(w(k−1)) + (w − w(k−1)) φ (module docstring), differentiable in ``w_out``."""
        self._check(theta, theta_prev, u, u_prev)
        assert u_prev is not None
        b = theta.shape[0]
        w = self._weights(b)
        th = self._np(theta)
        vel = self._velocity(th, self._np(theta_prev), self._np(u_prev), w, None)
        pred, _, _, _ = self._step(th, vel, self._np(u), w, None)
        phi = self.features(theta, theta_prev, u, u_prev)
        w_t: torch.Tensor = self.w_out
        if self.n_instances not in (1, b):
            w_t = w_t.repeat_interleave(b // self.n_instances, 0)
        return torch.from_numpy(pred).to(theta) + (phi * (w_t - w_t.detach())).sum(-1)

    def target_of(self, theta_next: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """The output's target: θ(k+1) (B, n) rad."""
        return theta_next

    def one_step_loss(self, theta_next: torch.Tensor, theta: torch.Tensor, theta_prev: torch.Tensor,
                      u: torch.Tensor, u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """½ Σ_{b,i} (θ_i(k+1) − θ̂_i(k+1))² (scalar); its gradient in w_out[b, i] is −Γ_{b,i} φ_{b,i}
        (the Lyapunov law's form, docs/model.md#adaptation)."""
        gamma = theta_next - self.output(theta, theta_prev, u, u_prev)
        return 0.5 * (gamma ** 2).sum()

    def input_response(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
                       u_prev: torch.Tensor | None, v: torch.Tensor) -> InputResponse:
        """θ̂(k+1) (B, n) rad with v (B, n) added to u(k) and u(k−1), without other offsets, and its
        n × n Jacobian in v (B, n, n), through the step and the velocity shooting (regular: v
        moves the joints through the arm's inertia). No gradient flows."""
        self._check(theta, theta_prev, u, u_prev)
        assert u_prev is not None
        b, n = theta.shape
        th, tp, un, upn, vn = (self._np(x) for x in (theta, theta_prev, u, u_prev, v))
        w = self._weights(b)
        vel, dvel = self._shoot(th, tp, upn + vn, w, None, with_input_tangent=True)
        assert dvel is not None
        q1, _, jq, _ = self._step(th, vel, un + vn, w, None, np.zeros((b, n, n)), dvel,
                                  np.broadcast_to(np.eye(n), (b, n, n)))
        assert jq is not None
        return InputResponse(torch.from_numpy(q1).to(theta), torch.from_numpy(np.ascontiguousarray(jq)).to(theta))

    def extra_repr(self) -> str:
        return (f"n_joints={self.n_joints}, hidden={self.hidden}, substeps={self.substeps}, "
                f"sample_time={self.sample_time}, n_instances={self.n_instances}")


class _HybridRollout(torch.autograd.Function):
    """:meth:`HybridPredictor.rollout` with its input Jacobian (every H·n input direction) for
    autograd's backward pass."""

    @staticmethod
    def forward(ctx, model: HybridPredictor, theta, theta_prev, inputs, u_prev, offset, input_offset):
        rows, horizon, n = inputs.shape
        eye = torch.eye(horizon * n, dtype=inputs.dtype, device=inputs.device).view(1, horizon, n, horizon * n)
        with torch.no_grad():
            out, jac = model.rollout_jet(theta, theta_prev, inputs.detach(), eye, u_prev, offset, input_offset)
        ctx.save_for_backward(jac)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        (jac,) = ctx.saved_tensors
        rows, horizon, n, _ = jac.shape
        grad_in = torch.einsum("bhn,bhnd->bd", grad_out, jac).view(rows, horizon, n)
        return None, None, None, grad_in, None, None, None
