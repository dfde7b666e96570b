"""The actuated arm: rigid body + joint friction + geared DC motors (SPEC §3, paper [7]–[12]).

With the armature inductance neglected, each joint obeys eq. [12]:

    (J_m + R² M(θ)) θ̈ + (B_m + K_E K_T / R_a) θ̇ + R² (C(θ, θ̇) + G(θ) + D(θ̇)) = R (K_T / R_a) V

with R = diag(gear ratios) (R = θ/θ_m), friction D_i = D_v θ̇_i + D_d tanh(θ̇_i / s) [8].
Written per joint i (R, J_m, … diagonal) this is solved for θ̈ with one batched linear solve.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from nnmpc.robot._linalg import spd_solve
from nnmpc.robot.description import RobotConfigError, SerialChainDescription, load_description
from nnmpc.robot.dynamics import RigidBodyDynamics
from nnmpc.robot.kinematics import SerialChainKinematics

PerJoint = float | Sequence[float] | Mapping[str, float]


def _per_joint(value: PerJoint, names: Sequence[str], key: str, positive: bool = False,
               nonnegative: bool = False) -> list[float]:
    """Expand a scalar, a list of n values or a {joint_name: value} mapping into n floats."""
    n = len(names)
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise RobotConfigError(f"{key}: unknown joint name(s) {unknown}; known: {list(names)}")
        missing = [j for j in names if j not in value]
        if missing:
            raise RobotConfigError(f"{key}: missing value(s) for joint(s) {missing}")
        out = [float(value[j]) for j in names]
    elif isinstance(value, (int, float)):
        out = [float(value)] * n
    else:
        out = [float(v) for v in value]
        if len(out) != n:
            raise RobotConfigError(f"{key}: expected {n} values (one per joint), got {len(out)}")
    for name, v in zip(names, out, strict=True):
        if not math.isfinite(v):
            raise RobotConfigError(f"{key}: value for {name} must be finite, got {v}")
        if positive and v <= 0:
            raise RobotConfigError(f"{key}: value for {name} must be > 0, got {v}")
        if nonnegative and v < 0:
            raise RobotConfigError(f"{key}: value for {name} must be >= 0, got {v}")
    return out


@dataclass(frozen=True)
class MotorParameters:
    """DC motor and gear constants, one value per joint (Table II).

    R_a: armature resistance Ω; K_E: back-EMF constant V s/rad; K_T: torque constant N m/A;
    B_m: motor viscous friction N m s/rad; J_m: rotor inertia kg m²; gear_ratios: R = θ/θ_m.
    """

    R_a: tuple[float, ...]
    K_E: tuple[float, ...]
    K_T: tuple[float, ...]
    B_m: tuple[float, ...]
    J_m: tuple[float, ...]
    gear_ratios: tuple[float, ...]


class ActuatedArm(nn.Module):
    """A robot: its description, kinematics, rigid-body dynamics, friction and motors.

    Build it with :func:`build_robot` (the Hydra ``robot`` group's target). All constants are
    float64 buffers; per-instance link masses and motor gains are passed to
    :meth:`joint_acceleration` by the plant, which owns the state.
    """

    gear_ratio: torch.Tensor
    rotor_inertia: torch.Tensor
    motor_damping: torch.Tensor
    voltage_gain: torch.Tensor
    viscous_friction: torch.Tensor
    coulomb_friction: torch.Tensor
    link_masses: torch.Tensor

    def __init__(self, description: SerialChainDescription, motors: MotorParameters, v_max: float,
                 viscous_friction: Sequence[float], coulomb_friction: Sequence[float],
                 friction_smoothing: float = 0.01, gravity: float = 9.81, link_radius: float = 0.03,
                 link_masses: Sequence[float] | None = None):
        super().__init__()
        self.description = description
        self.n_joints = description.n_joints
        self.v_max = float(v_max)
        self.friction_smoothing = float(friction_smoothing)
        self.kinematics = SerialChainKinematics(description, link_radius)
        self.dynamics = RigidBodyDynamics(self.kinematics, gravity)
        self.motors = motors
        f64 = torch.float64

        def buf(name: str, values: Sequence[float]) -> None:
            self.register_buffer(name, torch.tensor(list(values), dtype=f64))

        ratio = torch.tensor(motors.gear_ratios, dtype=f64)
        R_a, K_E, K_T = (torch.tensor(v, dtype=f64) for v in (motors.R_a, motors.K_E, motors.K_T))
        buf("gear_ratio", motors.gear_ratios)
        buf("rotor_inertia", motors.J_m)
        # (B_m + K_E K_T / R_a): motor-side damping
        self.register_buffer("motor_damping", torch.tensor(motors.B_m, dtype=f64) + K_E * K_T / R_a)
        # R K_T / R_a: volts to (motor-side, reflected) torque
        self.register_buffer("voltage_gain", ratio * K_T / R_a)
        buf("viscous_friction", viscous_friction)
        buf("coulomb_friction", coulomb_friction)
        masses = description.masses if link_masses is None else torch.tensor(list(link_masses), dtype=f64)
        self.register_buffer("link_masses", masses.clone())

    @property
    def u_max(self) -> torch.Tensor:
        """Input bound per joint (n,): the motors' voltage limit, V."""
        return torch.full((self.n_joints,), self.v_max, dtype=self.gear_ratio.dtype, device=self.gear_ratio.device)

    input_name = "voltage"
    input_unit = "V"
    input_symbol = "V"

    def stall_torque(self) -> torch.Tensor:
        """Joint-side torque at ±V_max and zero speed, K_T V_max / (R_a R) (n,), N m."""
        return self.voltage_gain * self.v_max / self.gear_ratio**2

    def no_load_speed(self) -> torch.Tensor:
        """Steady joint speed at V_max with friction, no gravity (n,), rad/s (linearised Coulomb)."""
        r2 = self.gear_ratio**2
        drive = self.voltage_gain * self.v_max - r2 * self.coulomb_friction
        return drive / (self.motor_damping + r2 * self.viscous_friction)

    def friction(self, qd: torch.Tensor) -> torch.Tensor:
        """Joint friction D(θ̇) = D_v θ̇ + D_d tanh(θ̇/s) (B, n), N m (eq. [8], sgn smoothed)."""
        return self.viscous_friction * qd + self.coulomb_friction * torch.tanh(qd / self.friction_smoothing)

    def joint_acceleration(self, q: torch.Tensor, qd: torch.Tensor, voltage: torch.Tensor,
                           masses: torch.Tensor | None = None,
                           motor_gain: torch.Tensor | None = None) -> torch.Tensor:
        """θ̈ from eq. [12] (B, n), rad/s².

        Args:
            q, qd: joint angles (B, n) rad and velocities (B, n) rad/s.
            voltage: motor voltages (B, n) V (not clipped here; the plant clips).
            masses: per-instance link masses (B, n) kg; default: the robot's.
            motor_gain: per-instance factor on each motor's torque constant (B, n); default 1.
        """
        terms = self.dynamics.terms(q, qd, self.link_masses if masses is None else masses)
        r = self.gear_ratio
        r2 = r * r
        lhs = self.rotor_inertia[:, None] * torch.eye(self.n_joints, dtype=q.dtype, device=q.device)
        lhs = lhs + r2[:, None] * terms.mass_matrix
        drive = self.voltage_gain * voltage if motor_gain is None else self.voltage_gain * motor_gain * voltage
        rhs = drive - self.motor_damping * qd - r2 * (terms.coriolis + terms.gravity + self.friction(qd))
        return spd_solve(lhs, rhs)

    def total_energy(self, q: torch.Tensor, qd: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """Kinetic energy of links and rotors plus potential energy (B,), J.

        Rotor kinetic energy is ½ J_m θ̇_m² = ½ (J_m / R²) θ̇²."""
        m = self.link_masses if masses is None else masses
        rotor = 0.5 * (self.rotor_inertia / self.gear_ratio**2 * qd**2).sum(-1)
        return self.dynamics.kinetic_energy(q, qd, m) + self.dynamics.potential_energy(q, m) + rotor


def build_robot(urdf: str = "paper4dof", ee_link: str | None = None, link_radius: float = 0.03,
                gravity: float = 9.81, motors: Mapping[str, PerJoint] | None = None,
                gear_ratios: PerJoint = (0.01, 0.01, 0.1, 0.1), v_max: float = 24.0,
                friction: Mapping[str, PerJoint] | None = None,
                link_masses: PerJoint | None = None) -> ActuatedArm:
    """Build the actuated arm from config values (the ``robot`` Hydra group's ``_target_``).

    Defaults are the paper robot (Table I/II, SPEC §3). Per-joint values may be a scalar, a list
    with one value per joint, or a mapping by joint name. ``link_masses`` overrides the URDF's
    (list per link, or a mapping by link name).

    Raises:
        RobotConfigError: naming the bad key, e.g. ``robot.gear_ratios``.
    """
    desc = load_description(urdf, ee_link)
    names = desc.joint_names
    mot: dict[str, PerJoint] = {"R_a": 6.51, "K_E": 0.7, "K_T": 0.5, "B_m": 6.4e-3, "J_m": 0.2}
    if motors is not None:
        unknown = [k for k in motors if k not in mot]
        if unknown:
            raise RobotConfigError(f"robot.motors: unknown key(s) {unknown}; known: {sorted(mot)}")
        mot.update(dict(motors))
    params = {k: tuple(_per_joint(v, names, f"robot.motors.{k}", positive=k in ("R_a", "K_T", "J_m"),
                                  nonnegative=True)) for k, v in mot.items()}
    ratios = tuple(_per_joint(gear_ratios, names, "robot.gear_ratios"))
    for name, r in zip(names, ratios, strict=True):
        if r == 0:
            raise RobotConfigError(f"robot.gear_ratios: value for {name} must be non-zero, got {r}")
    if not (math.isfinite(float(v_max)) and v_max > 0):
        raise RobotConfigError(f"robot.v_max: must be > 0, got {v_max}")
    if not (math.isfinite(float(link_radius)) and link_radius >= 0):
        raise RobotConfigError(f"robot.link_radius: must be >= 0, got {link_radius}")
    if not math.isfinite(float(gravity)):
        raise RobotConfigError(f"robot.gravity: must be finite, got {gravity}")
    fr: dict[str, PerJoint] = {"D_v": 1.0, "D_d": 0.5, "smoothing": 0.01}
    if friction is not None:
        unknown = [k for k in friction if k not in fr]
        if unknown:
            raise RobotConfigError(f"robot.friction: unknown key(s) {unknown}; known: {sorted(fr)}")
        fr.update(dict(friction))
    D_v = _per_joint(fr["D_v"], names, "robot.friction.D_v", nonnegative=True)
    D_d = _per_joint(fr["D_d"], names, "robot.friction.D_d", nonnegative=True)
    smoothing = float(fr["smoothing"])  # type: ignore[arg-type,unused-ignore]
    if not smoothing > 0:
        raise RobotConfigError(f"robot.friction.smoothing: must be > 0, got {smoothing}")
    masses = None
    if link_masses is not None:
        masses = _per_joint(link_masses, desc.link_names, "robot.link_masses", nonnegative=True)
    for name, m in zip(desc.link_names, desc.masses.tolist() if masses is None else masses, strict=True):
        if m < 0:
            raise RobotConfigError(f"robot.link_masses: mass of {name} must be >= 0, got {m}")
    return ActuatedArm(desc, MotorParameters(gear_ratios=ratios, **params), float(v_max), D_v, D_d,
                       smoothing, float(gravity), float(link_radius), masses)
