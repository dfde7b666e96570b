"""The simulated "real robot": B independent arms integrated with RK4 under zero-order hold.

The plant owns the true state and parameters. The controller side only ever sees what
:meth:`Plant.step` and :meth:`Plant.reset` return: the measured joint angles θ(k).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

import torch

from nnmpc.robot.description import RobotConfigError
from nnmpc.robot.motors import ActuatedArm

log = logging.getLogger(__name__)

COMPILE_CACHE = Path(__file__).resolve().parents[2] / ".torch_compile_cache"


def rk4_step(acceleration: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], q: torch.Tensor,
             qd: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """One classical RK4 step of length h (s) of q̈ = acceleration(q, q̇); returns (q, q̇) after it."""
    a1 = acceleration(q, qd)
    v2 = qd + 0.5 * h * a1
    a2 = acceleration(q + 0.5 * h * qd, v2)
    v3 = qd + 0.5 * h * a2
    a3 = acceleration(q + 0.5 * h * v2, v3)
    v4 = qd + h * a3
    a4 = acceleration(q + h * v3, v4)
    return (q + (h / 6.0) * (qd + 2.0 * v2 + 2.0 * v3 + v4),
            qd + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4))


class Plant:
    """B copies of an :class:`~nnmpc.robot.motors.ActuatedArm` stepped at sample period T.

    Args:
        robot: the arm (nominal parameters; per-instance changes live in the plant).
        sample_time: T in s (SPEC §4: 0.5).
        substeps: RK4 steps per sample period (≥ 1).
        batch_size: B, number of independent robots.
        dtype, device: of the state.
        theta0: default initial angles (n,) or (B, n) rad; SPEC §9's (0, 0.6, −1.2, 0.6) if None
            and the robot has 4 joints, else zeros.
        compile: integrate with a ``torch.compile``-d RK4 substep (fused C++ loops). It pays off
            for long runs and large B; the first step compiles (tens of seconds, cached in
            ``.torch_compile_cache`` inside the project unless TORCHINDUCTOR_CACHE_DIR is set).

    State (read by the experiment side and tests, never by a controller): ``theta``, ``theta_dot``
    (B, n), ``time`` (s), ``link_masses`` and ``motor_gain`` (B, n), ``clip_count`` (B, n) —
    how many commanded voltages were outside ±V_max and clipped — and ``substep_theta``
    (B, substeps + 1, n), the angles at every RK4 node of the last period.
    """

    def __init__(self, robot: ActuatedArm, sample_time: float = 0.5, substeps: int = 10,
                 batch_size: int = 1, dtype: torch.dtype = torch.float64,
                 device: torch.device | str | None = None, theta0: torch.Tensor | None = None,
                 compile: bool = False):
        if not sample_time > 0:
            raise RobotConfigError(f"plant.sample_time: must be > 0, got {sample_time}")
        if int(substeps) != substeps or substeps < 1:
            raise RobotConfigError(f"plant.substeps: must be an integer >= 1, got {substeps}")
        if int(batch_size) != batch_size or batch_size < 1:
            raise RobotConfigError(f"plant.batch_size: must be an integer >= 1, got {batch_size}")
        self.robot = robot.to(device=device, dtype=dtype)
        self.sample_time = float(sample_time)
        self.substeps = int(substeps)
        self.batch_size = int(batch_size)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        n = robot.n_joints
        if theta0 is None:
            default = [0.0, 0.6, -1.2, 0.6] if n == 4 else [0.0] * n
            theta0 = torch.tensor(default, dtype=dtype)
        self._theta0 = self._batched(theta0, "theta0")
        self.compiled = bool(compile)
        self._substep = self._rk4_substep
        if self.compiled:
            os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(COMPILE_CACHE))
            self._substep = torch.compile(self._rk4_substep, dynamic=False, fullgraph=True)
        self.reset()

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def _batched(self, x: torch.Tensor, name: str) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=self.dtype, device=self.device)
        if x.shape[-1] != self.n_joints or x.dim() > 2 or (x.dim() == 2 and x.shape[0] not in (1, self.batch_size)):
            raise ValueError(f"{name}: expected ({self.n_joints},) or ({self.batch_size}, {self.n_joints}), "
                             f"got {tuple(x.shape)}")
        return x.expand(self.batch_size, self.n_joints).clone()

    def reset(self, theta0: torch.Tensor | None = None, theta_dot0: torch.Tensor | None = None) -> torch.Tensor:
        """Restart at rest (or at ``theta_dot0``) with nominal parameters; returns θ(0) (B, n)."""
        self.theta = self._theta0.clone() if theta0 is None else self._batched(theta0, "theta0")
        self.theta_dot = (torch.zeros_like(self.theta) if theta_dot0 is None
                          else self._batched(theta_dot0, "theta_dot0"))
        self.time = 0.0
        self.step_count = 0
        self.link_masses = self.robot.link_masses.expand(self.batch_size, -1).clone()
        self.motor_gain = torch.ones_like(self.theta)
        self.clip_count = torch.zeros(self.batch_size, self.n_joints, dtype=torch.long, device=self.device)
        self.substep_theta = self.theta[:, None].clone()
        return self.theta.clone()

    def _instances(self, instances) -> slice | torch.Tensor:
        if instances is None:
            return slice(None)
        idx = torch.as_tensor(instances, dtype=torch.long).reshape(-1)
        if idx.numel() and (idx.min() < 0 or idx.max() >= self.batch_size):
            raise ValueError(f"instances: indices must be in 0..{self.batch_size - 1}, got {idx.tolist()}")
        return idx

    def set_link_mass(self, link: int | str, mass: float, instances=None) -> None:
        """Set a link's true mass in kg (1-based link number or link name), for all or some
        instances. Its inertia scales with it (uniform density)."""
        if not mass >= 0:
            raise ValueError(f"mass: must be >= 0 kg, got {mass}")
        j = self.robot.description.link_index(link)
        self.link_masses[self._instances(instances), j] = float(mass)

    def set_motor_gain(self, joint: int | str, factor: float, instances=None) -> None:
        """Scale one motor's torque constant (1-based joint number or joint name); 1 is nominal."""
        names = self.robot.description.joint_names
        if isinstance(joint, str):
            if joint not in names:
                raise ValueError(f"joint: unknown joint {joint!r}; known: {list(names)}")
            j = names.index(joint)
        else:
            if not 1 <= joint <= self.n_joints:
                raise ValueError(f"joint: joint number {joint} outside 1..{self.n_joints}")
            j = joint - 1
        self.motor_gain[self._instances(instances), j] = float(factor)

    def _rk4_substep(self, q: torch.Tensor, qd: torch.Tensor, v: torch.Tensor, masses: torch.Tensor,
                     gain: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
        """One classical RK4 step of length h (s) of eq. [12] with the voltage held."""
        return rk4_step(lambda q_, qd_: self.robot.joint_acceleration(q_, qd_, v, masses, gain), q, qd, h)

    @torch.no_grad()
    def step(self, voltage: torch.Tensor) -> torch.Tensor:
        """Apply ``voltage`` (B, n) V, held over one period, and return θ(k+1) (B, n) rad.

        Non-finite entries are applied as 0 V; values outside ±V_max are clipped and counted."""
        v = self._batched(voltage, "voltage")
        v = torch.nan_to_num(v, nan=0.0)
        vmax = self.robot.v_max
        self.clip_count += (v.abs() > vmax).long()
        v = v.clamp(-vmax, vmax)
        h = self.sample_time / self.substeps
        q, qd = self.theta, self.theta_dot
        nodes = [q]
        for _ in range(self.substeps):
            q, qd = self._substep(q, qd, v, self.link_masses, self.motor_gain, h)
            nodes.append(q)
        self.theta, self.theta_dot = q, qd
        self.substep_theta = torch.stack(nodes, 1)
        self.step_count += 1
        self.time = self.step_count * self.sample_time
        return q.clone()

    def energy(self) -> torch.Tensor:
        """Total mechanical energy (links, rotors, gravity) of each instance (B,), J."""
        return self.robot.total_energy(self.theta, self.theta_dot, self.link_masses)
