"""The simulated "real robot": B independent arms integrated with RK4 under zero-order hold.

The plant owns the true state and parameters. The controller side only ever sees what
:meth:`Plant.step` and :meth:`Plant.reset` return: the measured joint angles θ(k).

A real arm is never its URDF: :class:`PlantMismatch` says how one plant instance differs from
the description the models were pretrained on (a payload at the end effector, friction and
armature factors, a payload picked up mid-run), and a real arm does not spin through its joint
limits: the plant has hard, inelastic joint stops (:class:`~nnmpc.robot.backends.JointStops`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import torch

from nnmpc.params import int_ge, problems, raise_problems
from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.backends import JointStops, PlantBackend, PlantParameters, pinocchio_available
from nnmpc.robot.backends.torch_backend import COMPILE_CACHE, TorchBackend, rk4_step
from nnmpc.robot.errors import RobotConfigError
from nnmpc.runspec import RunSpec

__all__ = ["AUTO_PINOCCHIO_MAX_BATCH", "COMPILE_CACHE", "MISMATCH_KEYS", "Payload", "Plant", "PlantMismatch",
           "rk4_step"]

log = logging.getLogger(__name__)

BACKENDS = ("auto", "torch", "pinocchio", "mujoco")
# backend="auto" integrates with pinocchio up to this many instances (float64, CPU, not compiled),
# with eager torch above. benchmarks/plant.py (one torch thread) measured pinocchio at 0.22-0.34 ms
# per instance and period for every B, eager torch at 18-22 ms for B = 1 and 0.33-0.89 ms per
# instance at B = 1024: pinocchio was faster at every measured B up to 1024, the largest measured.
AUTO_PINOCCHIO_MAX_BATCH = 1024


#: the keys of a plant mismatch (``scenario.mismatch``)
MISMATCH_KEYS = ("payload", "viscous_scale", "coulomb", "armature_scale", "pickup")


def _scalar(value: Any, key: str, allowed: str, positive: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(float(value))
    if not ok or float(value) < 0 or (positive and float(value) == 0):
        raise RobotConfigError(f"{key}={value!r} is invalid: allowed {allowed}")
    return float(value)


def _per_joint(value: Any, key: str, allowed: str, n_joints: int | None) -> float | tuple[float, ...]:
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if n_joints is not None and len(value) != n_joints:
            raise RobotConfigError(f"{key}={list(value)!r} is invalid: allowed one number or {n_joints} "
                                   f"(one per joint), each {allowed}")
        return tuple(_scalar(v, f"{key}[{i}]", allowed) for i, v in enumerate(value))
    return _scalar(value, key, allowed)


@dataclass(frozen=True)
class Payload:
    """A point mass of ``mass`` kg picked up at the end effector at ``time`` s."""

    time: float
    mass: float


@dataclass(frozen=True)
class PlantMismatch:
    """How one plant instance differs from the robot description (and so from the models
    pretrained on it); the controller never sees it.

    payload: a point mass at the end-effector point from the start, kg (≥ 0; it changes the last
        link's mass, COM and inertia, :meth:`~nnmpc.robot.arm.ActuatedArm.payload_terms`).
    viscous_scale: factor on the viscous joint friction D_v (one for all joints or one per joint; ≥ 0).
    coulomb: the Coulomb joint friction D_d in N m (one or one per joint; ≥ 0), or None: the robot's.
    armature_scale: factor on the reflected rotor inertia (one or one per joint; ≥ 0).
    pickup: a :class:`Payload` added mid-run (a world event, like scenario S4's mass change), or None.
    """

    payload: float = 0.0
    viscous_scale: float | tuple[float, ...] = 1.0
    coulomb: float | tuple[float, ...] | None = None
    armature_scale: float | tuple[float, ...] = 1.0
    pickup: Payload | None = None

    @classmethod
    def from_config(cls, value: Mapping[str, Any] | None, key: str = "scenario.mismatch",
                    n_joints: int | None = None) -> PlantMismatch:
        """From ``{payload, viscous_scale, coulomb, armature_scale, pickup: {time, mass}}`` (each
        optional; None or {}: no mismatch). Errors name the key (``scenario.mismatch.payload``)."""
        if value is None:
            return cls()
        if not isinstance(value, Mapping):
            raise RobotConfigError(f"{key}={value!r} is invalid: allowed a mapping with keys {list(MISMATCH_KEYS)}")
        unknown = [k for k in value if k not in MISMATCH_KEYS]
        if unknown:
            raise RobotConfigError(f"{key}: unknown key(s) {unknown}: allowed {list(MISMATCH_KEYS)}")
        payload = _scalar(value.get("payload", 0.0) or 0.0, f"{key}.payload", "a finite number >= 0 kg")
        viscous = _per_joint(value.get("viscous_scale", 1.0), f"{key}.viscous_scale", "a finite factor >= 0",
                             n_joints)
        coulomb = value.get("coulomb")
        if coulomb is not None:
            coulomb = _per_joint(coulomb, f"{key}.coulomb", "a finite number >= 0 N m", n_joints)
        armature = _per_joint(value.get("armature_scale", 1.0), f"{key}.armature_scale", "a finite factor >= 0",
                              n_joints)
        pickup = value.get("pickup")
        event = None
        if pickup is not None:
            allowed = "{time: s >= 0, mass: kg >= 0}"
            if not isinstance(pickup, Mapping) or set(pickup) - {"time", "mass"}:
                raise RobotConfigError(f"{key}.pickup={pickup!r} is invalid: allowed {allowed}")
            event = Payload(_scalar(pickup.get("time"), f"{key}.pickup.time", "a finite time >= 0 s"),
                            _scalar(pickup.get("mass", 1.0), f"{key}.pickup.mass", "a finite number >= 0 kg"))
        return cls(payload, viscous, coulomb, armature, event)

    @property
    def is_nominal(self) -> bool:
        """True when the plant is exactly as described (and nothing is picked up)."""
        return self == PlantMismatch()


class Plant:
    """B copies of an :class:`~nnmpc.robot.arm.ActuatedArm` stepped at sample period T.

    Args:
        robot: the arm (nominal parameters; per-instance changes live in the plant).
        sample_time: T in s; default: the robot config's ``sample_time``.
        substeps: RK4 steps per sample period (≥ 1).
        batch_size: B, number of independent robots.
        dtype, device: of the state.
        theta0: default initial angles (n,) or (B, n) rad; default: the robot config's ``theta0``.
        compile: integrate with a ``torch.compile``-d RK4 substep (torch backend only).
        backend: ``torch`` (batched torch dynamics), ``pinocchio`` (pinocchio's ABA, float64,
            one instance at a time) or ``auto``: pinocchio for float64 CPU plants of at most
            :data:`AUTO_PINOCCHIO_MAX_BATCH` instances, not compiled, when pinocchio is installed;
            torch otherwise; ``mujoco``: MuJoCo (:mod:`nnmpc.robot.backends.mujoco_backend`,
            float64 on the CPU; its own joint limits instead of ``joint_stops``). ``backend_name``
            says which one runs.
        backend_options: the ``mujoco`` backend's ``plant.mujoco`` values, one mapping or one per robot.
        joint_stops: hard stops at the description's position limits of its revolute joints
            (``plant.joint_stops``; continuous joints have none): after every RK4 step an angle
            beyond a limit is put back on it and its velocity into the stop is zeroed (inelastic).

    State (read by the experiment side and tests, never by a controller): ``theta``, ``theta_dot``
    (B, n), ``time`` (s), ``link_masses`` and ``motor_gain`` (B, n), ``clip_count`` (B, n) —
    how many commanded inputs were outside ±u_max and clipped —, ``stop_count`` (B, n) — in how
    many periods the joint was on a stop (struck it or was pressed against it) — and
    ``substep_theta`` (B, substeps + 1, n), the angles at every RK4 node of the last period.
    The true mismatch of each instance (:meth:`set_mismatch`): ``payload`` (B,) kg,
    ``viscous_scale``, ``coulomb`` (N m), ``armature_scale`` (B, n).
    """

    def __init__(self, robot: ActuatedArm, sample_time: float | None = None,
                 substeps: Annotated[int, int_ge(1, "(RK4 steps per sample)")] = 10,
                 batch_size: int = 1, dtype: torch.dtype = torch.float64,
                 device: torch.device | str | None = None, theta0: torch.Tensor | None = None,
                 compile: bool = False, backend: str = "auto", joint_stops: bool = True,
                 backend_options: Any = None):
        if sample_time is None:
            if "sample_time" not in robot.run_defaults:
                raise RobotConfigError("plant.sample_time: not given and the robot config has none")
            sample_time = float(robot.run_defaults["sample_time"])
        raise_problems(RunSpec.sample_time_problems(sample_time, "plant.")
                       + problems(Plant, {"substeps": substeps}, "plant."), RobotConfigError)
        if int(batch_size) != batch_size or batch_size < 1:
            raise RobotConfigError(f"plant.batch_size: must be an integer >= 1, got {batch_size}")
        if backend not in BACKENDS:
            raise RobotConfigError(f"plant.backend: {backend!r} is not one of {', '.join(BACKENDS)}")
        if not isinstance(joint_stops, bool):
            raise RobotConfigError(f"plant.joint_stops: must be true or false, got {joint_stops!r}")
        self.robot = robot.to(device=device, dtype=dtype)
        self.sample_time = float(sample_time)
        self.substeps = int(substeps)
        self.batch_size = int(batch_size)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        n = robot.n_joints
        if theta0 is None:
            theta0 = torch.tensor(robot.run_defaults.get("theta0", [0.0] * n), dtype=dtype)
        self._theta0 = self._batched(theta0, "theta0")
        self.compiled = bool(compile)
        self.backend_options = backend_options
        self.stops: JointStops | None = self._stops() if joint_stops else None
        self.backend: PlantBackend = self._backend(backend)
        self.reset()

    def _stops(self) -> JointStops:
        """The stops at the limits of the revolute joints (±inf for continuous ones)."""
        d = self.robot.description
        revolute = torch.tensor([t == "revolute" for t in d.joint_types], device=self.device)
        lower = d.lower.to(dtype=self.dtype, device=self.device)
        upper = d.upper.to(dtype=self.dtype, device=self.device)
        inf = torch.full_like(lower, math.inf)
        return JointStops(torch.where(revolute, lower, -inf), torch.where(revolute, upper, inf))

    @property
    def backend_name(self) -> str:
        """``torch``, ``pinocchio`` or ``mujoco``: the engine that integrates."""
        return self.backend.name

    def _backend(self, choice: str) -> PlantBackend:
        pin_ok = self.dtype == torch.float64 and self.device.type == "cpu" and not self.compiled
        if choice == "mujoco":
            if self.dtype != torch.float64 or self.device.type != "cpu" or self.compiled:
                raise RobotConfigError("plant.backend: mujoco integrates float64 on the CPU without torch.compile; "
                                       f"got dtype={self.dtype}, device={self.device}, compile={self.compiled}")
            from nnmpc.robot.backends.mujoco_backend import MujocoBackend

            return MujocoBackend(self.robot, self.batch_size, self.backend_options)
        if choice == "pinocchio":
            if not pin_ok:
                raise RobotConfigError("plant.backend: pinocchio integrates float64 on the CPU without "
                                       f"torch.compile; got dtype={self.dtype}, device={self.device}, "
                                       f"compile={self.compiled}")
            if not pinocchio_available():
                raise RobotConfigError("plant.backend: pinocchio is not installed (pip install pin)")
        elif choice == "auto":
            choice = ("pinocchio" if pin_ok and self.batch_size <= AUTO_PINOCCHIO_MAX_BATCH
                      and pinocchio_available() else "torch")
        if choice == "pinocchio":
            from nnmpc.robot.backends.pinocchio_backend import PinocchioBackend

            return PinocchioBackend(self.robot)
        return TorchBackend(self.robot, compile=self.compiled)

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
        """Restart at rest (or at ``theta_dot0``) with nominal parameters (no mismatch); returns
        θ(0) (B, n)."""
        self.theta = self._theta0.clone() if theta0 is None else self._batched(theta0, "theta0")
        self.theta_dot = (torch.zeros_like(self.theta) if theta_dot0 is None
                          else self._batched(theta_dot0, "theta_dot0"))
        self.time = 0.0
        self.step_count = 0
        self.link_masses = self.robot.link_masses.expand(self.batch_size, -1).clone()
        self.motor_gain = torch.ones_like(self.theta)
        self.payload = torch.zeros(self.batch_size, dtype=self.dtype, device=self.device)
        self.viscous_scale = torch.ones_like(self.theta)
        self.coulomb = self.robot.friction.coulomb.to(self.theta).expand(self.batch_size, -1).clone()
        self.armature_scale = torch.ones_like(self.theta)
        self.clip_count = torch.zeros(self.batch_size, self.n_joints, dtype=torch.long, device=self.device)
        self.stop_count = torch.zeros_like(self.clip_count)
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
        """Scale one actuator's input gain (the DC motor's torque constant, the torque source's
        torque) at a joint given by 1-based number or name; 1 is nominal."""
        j = self.robot.description.joint_index(joint)
        self.motor_gain[self._instances(instances), j] = float(factor)

    def set_payload(self, mass: float, instances=None) -> None:
        """Set the point mass at the end effector, kg (≥ 0; 0: none), for all or some instances."""
        if not (math.isfinite(mass) and mass >= 0):
            raise ValueError(f"payload: must be a finite mass >= 0 kg, got {mass}")
        self.payload[self._instances(instances)] = float(mass)

    def set_mismatch(self, mismatch: PlantMismatch, instances=None) -> None:
        """Make the instances (all or some) differ from the description as ``mismatch`` says
        (its payload, friction and armature; its ``pickup`` is an event for the world to apply
        with :meth:`set_payload`)."""
        idx = self._instances(instances)

        def row(value: float | Sequence[float]) -> torch.Tensor:
            return torch.as_tensor(value, dtype=self.dtype, device=self.device).expand(self.n_joints)

        self.set_payload(mismatch.payload, instances)
        self.viscous_scale[idx] = row(mismatch.viscous_scale)
        if mismatch.coulomb is not None:
            self.coulomb[idx] = row(mismatch.coulomb)
        self.armature_scale[idx] = row(mismatch.armature_scale)

    def parameters(self) -> PlantParameters:
        """The true parameters the backends integrate; the mismatch fields are None where every
        instance is as described."""

        def unless(x: torch.Tensor, nominal: torch.Tensor | float) -> torch.Tensor | None:
            return None if bool((x == nominal).all()) else x

        return PlantParameters(self.link_masses, self.motor_gain, unless(self.viscous_scale, 1.0),
                               unless(self.coulomb, self.robot.friction.coulomb.to(self.coulomb)),
                               unless(self.armature_scale, 1.0), unless(self.payload, 0.0), self.stops)

    def dynamics_overrides(self) -> dict[str, torch.Tensor]:
        """The true mismatch as keyword arguments of :meth:`ActuatedArm.joint_acceleration`
        (for the oracle model, which reads the true plant)."""
        return self.parameters().dynamics_overrides()

    @torch.no_grad()
    def step(self, u: torch.Tensor) -> torch.Tensor:
        """Apply the actuator input ``u`` (B, n) (V or N m, the robot's ``input_unit``), held over
        one period, and return θ(k+1) (B, n) rad.

        Non-finite entries are applied as 0; values outside ±u_max are clipped and counted.
        A joint found on a stop at any RK4 node of the period counts one in ``stop_count``."""
        u = self._batched(u, "u")
        u = torch.nan_to_num(u, nan=0.0)
        u_max = self.robot.u_max
        self.clip_count += (u.abs() > u_max).long()
        u = torch.clamp(u, -u_max, u_max)
        h = self.sample_time / self.substeps
        q, qd, nodes = self.backend.advance(self.theta, self.theta_dot, u, self.parameters(), h, self.substeps)
        if self.stops is not None:  # a stopped angle is exactly on its limit
            later = nodes[:, 1:]
            self.stop_count += ((later == self.stops.lower) | (later == self.stops.upper)).any(1).long()
        self.theta, self.theta_dot = q, qd
        self.substep_theta = nodes
        self.step_count += 1
        self.time = self.step_count * self.sample_time
        return q.clone()

    def energy(self) -> torch.Tensor:
        """Total mechanical energy (links, rotors, payload, gravity) of each instance (B,), J."""
        p = self.parameters()
        extra = {k: v for k, v in (("armature_scale", p.armature_scale), ("payload", p.payload)) if v is not None}
        return self.robot.total_energy(self.theta, self.theta_dot, self.link_masses, **extra)
