"""Oracle prediction model: a copy of the true plant dynamics, told the true state.

It implements :class:`~nnmpc.predictors.base.JointPredictionModel` so it drops into the NMPC in
place of the learned joint MLPs; with it, what remains of a tracking error is control error, not
model error (issue 4). It integrates eq. [12] (``ActuatedArm.joint_acceleration``) with
fixed-step RK4 under zero-order hold, in torch, so its rollout is differentiable in the inputs.
It may use fewer RK4 substeps than the plant (the dynamics are not stiff: the motor time constant
is about 3.3 s against T = 0.5 s), trading a small integration error for speed.

The measured angles alone do not fix the state: θ̇(k) is needed. It is told the true θ̇, link
masses and motor gains (and, from an attached plant, its mismatch: payload, friction, armature,
:class:`~nnmpc.robot.plant.PlantMismatch`) either once per sample (:meth:`OraclePredictor.observe`) or by reading an
attached :class:`~nnmpc.robot.plant.Plant` at every call (:meth:`OraclePredictor.attach`).
Without either it estimates θ̇(k) ≈ (θ(k) − θ(k−1)) / T (then it is no longer exact).
A rollout batch that is a multiple m of the observed batch (e.g. multi-start) repeats each
observed row m times (problem-major).
"""

from __future__ import annotations

import copy

import torch

from nnmpc.params import raise_problems
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.plant import Plant, rk4_step
from nnmpc.runspec import RunSpec

__all__ = ["OraclePredictor"]


class OraclePredictor(JointPredictionModel):
    """θ̂(k+1) = RK4 of the true dynamics from (θ(k), θ̇(k)) with u(k) held over T.

    Args:
        robot: the true robot (a deep copy is kept, so later changes to ``robot`` do not leak in).
        sample_time: T in s.
        substeps: RK4 steps per sample (the plant uses 10; 2 is accurate to about 1e-4 rad).
        plant: optional plant to read the true θ̇, link masses and motor gains from.
        dtype: dtype of the internal robot copy.
    """

    def __init__(
        self,
        robot: ActuatedArm,
        sample_time: float,
        substeps: int = 2,
        plant: Plant | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__()
        raise_problems(RunSpec.sample_time_problems(sample_time, "model."))
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"oracle.substeps: must be an integer >= 1, got {substeps}")
        self.robot = copy.deepcopy(robot).to(dtype=dtype)
        self.sample_time = float(sample_time)
        self.substeps = int(substeps)
        self.plant = plant
        self.theta_dot: torch.Tensor | None = None
        self.link_masses: torch.Tensor | None = None
        self.motor_gain: torch.Tensor | None = None

    def attach(self, plant: Plant | None) -> OraclePredictor:
        """Read the true state from ``plant`` at every call (None detaches); returns self."""
        self.plant = plant
        return self

    def observe(
        self,
        theta_dot: torch.Tensor,
        link_masses: torch.Tensor | None = None,
        motor_gain: torch.Tensor | None = None,
    ) -> None:
        """Tell the true θ̇(k) (B, n) rad/s, and optionally link masses (B, n) kg and motor gains
        (B, n) for the next calls."""
        self.theta_dot = theta_dot.detach().clone()
        self.link_masses = None if link_masses is None else link_masses.detach().clone()
        self.motor_gain = None if motor_gain is None else motor_gain.detach().clone()

    def _rows(self, x: torch.Tensor | None, batch: int, like: torch.Tensor) -> torch.Tensor | None:
        if x is None:
            return None
        x = x.to(dtype=like.dtype, device=like.device)
        if x.shape[0] == batch or x.shape[0] == 1:
            return x.expand(batch, -1)
        if batch % x.shape[0] == 0:
            return x.repeat_interleave(batch // x.shape[0], 0)
        raise ValueError(f"oracle: state has {x.shape[0]} rows, cannot serve a batch of {batch}")

    def _state(self, theta: torch.Tensor, theta_prev: torch.Tensor):
        batch = theta.shape[0]
        m: torch.Tensor | None
        gain: torch.Tensor | None
        overrides: dict[str, torch.Tensor] = {}
        if self.plant is not None:
            qd, m, gain = self.plant.theta_dot, self.plant.link_masses, self.plant.motor_gain
            overrides = self.plant.dynamics_overrides()
        elif self.theta_dot is not None:
            qd, m, gain = self.theta_dot, self.link_masses, self.motor_gain
        else:
            qd, m, gain = (theta - theta_prev) / self.sample_time, None, None
        per_row = {}  # the payload (B,) as a column for _rows, then back
        for k, v in overrides.items():
            r = self._rows(v if v.dim() == 2 else v[:, None], batch, theta)
            assert r is not None
            per_row[k] = r if v.dim() == 2 else r[:, 0]
        return self._rows(qd, batch, theta), self._rows(m, batch, theta), self._rows(gain, batch, theta), per_row

    def _advance(self, q, qd, v, masses, gain, overrides):
        """One sample period of RK4 from (q, qd) with u v held."""
        h = self.sample_time / self.substeps

        def acc(q_: torch.Tensor, qd_: torch.Tensor) -> torch.Tensor:
            return self.robot.joint_acceleration(q_, qd_, v, masses, gain, **overrides)

        for _ in range(self.substeps):
            q, qd = rk4_step(acc, q, qd, h)
        return q, qd

    def _clip(self, u: torch.Tensor) -> torch.Tensor:
        bound = self.robot.u_max.to(u.dtype)
        return torch.maximum(torch.minimum(u, bound), -bound)  # what the plant applies

    def step(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1) (B, n) rad from θ(k), θ(k−1) (B, n) rad and u(k) (B, n) (``u_prev``,
        u(k−1), is accepted and not used: the state is (θ, θ̇))."""
        qd, m, gain, overrides = self._state(theta, theta_prev)
        return self._advance(theta, qd, self._clip(u), m, gain, overrides)[0]

    def rollout(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        inputs: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1 … k+H) (B, H, n) rad for inputs (B, H, n); differentiable in the inputs
        (``u_prev`` is accepted and not used)."""
        if inputs.dim() != 3:
            raise ValueError(f"inputs must be (B, H, n), got {tuple(inputs.shape)}")
        qd, m, gain, overrides = self._state(theta, theta_prev)
        q = theta
        out = []
        for j in range(inputs.shape[1]):
            q, qd = self._advance(q, qd, self._clip(inputs[:, j]), m, gain, overrides)
            out.append(q)
        return torch.stack(out, 1)
