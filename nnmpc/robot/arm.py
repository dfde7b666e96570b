"""The actuated arm: rigid body + joint friction + an actuator (docs/model.md#plant, #arms; paper [7]–[12]).

Every joint obeys

    (M(θ) + diag(J)) θ̈ + C(θ, θ̇) + G(θ) + D(θ̇) = k ⊙ g ⊙ u − b ⊙ θ̇

with the actuator's armature J, input gain k, per-instance gain factor g and damping b
(:mod:`nnmpc.robot.actuators`) and the joint friction D [8]; an actuator with
``gravity_compensation`` adds G(θ) of the nominal link masses to the right-hand side (the robot's
own compensation: with nominal masses G cancels). For the paper's DC motors this is
eq. [12] divided by R²; for a torque-controlled arm k = 1, b = 0. It is solved for θ̈ with one
batched linear solve. :func:`build_robot` makes the arm from a robot config (``conf/robot/*.yaml``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from nnmpc.robot._linalg import spd_solve
from nnmpc.robot.actuators import Actuator, MotorParameters, build_actuator
from nnmpc.robot.collision import CapsuleSet, build_capsules
from nnmpc.robot.config import check_keys, packaged_robot_config, per_joint, to_plain
from nnmpc.robot.description import SerialChainDescription, load_description
from nnmpc.robot.dynamics import RigidBodyDynamics
from nnmpc.robot.errors import RobotConfigError
from nnmpc.robot.friction import JointFriction
from nnmpc.robot.kinematics import SerialChainKinematics

ROBOT_KEYS = ("ee_link", "actuator", "friction", "capsules", "link_radius", "gravity", "link_masses", "limits",
              "continuous_range", "sample_time", "horizon", "control_horizon", "theta0")
# What a URDF without a packaged robot config gets (the torque-controlled arm of docs/model.md#run-defaults).
GENERIC_DEFAULTS: dict[str, Any] = {
    "ee_link": None, "actuator": {"type": "torque"}, "friction": {"D_v": 0.0, "D_d": 0.0, "smoothing": 0.01},
    "capsules": "auto", "link_radius": 0.03, "gravity": 9.81, "link_masses": None, "limits": None,
    "continuous_range": None, "sample_time": 0.1, "horizon": 10, "control_horizon": 3, "theta0": None,
}


class ActuatedArm(nn.Module):
    """A robot: its description, kinematics (with collision capsules), rigid-body dynamics,
    joint friction and actuator.

    Build it with :func:`build_robot` (the Hydra ``robot`` group's target). All constants are
    float64 buffers; per-instance link masses and actuator gains are passed to
    :meth:`joint_acceleration` by the plant, which owns the state.

    Args:
        description: the chain.
        actuator: what turns the input u into joint torque.
        friction: the joint friction.
        capsules: the collision capsules, or a radius for one chain capsule per link (m).
        gravity: m/s² along −z of the world frame.
        link_masses: (n,) kg overriding the URDF's (inertias scale with them).
        run_defaults: the robot config's ``sample_time``, ``horizon``, ``control_horizon``, ``theta0``.
    """

    link_masses: torch.Tensor

    def __init__(self, description: SerialChainDescription, actuator: Actuator, friction: JointFriction,
                 capsules: CapsuleSet | float = 0.03, gravity: float = 9.81,
                 link_masses: Sequence[float] | None = None, run_defaults: Mapping[str, Any] | None = None):
        super().__init__()
        if actuator.n_joints != description.n_joints:
            raise RobotConfigError(f"robot.actuator: has {actuator.n_joints} joints, the chain {description.n_joints}")
        self.description = description
        self.n_joints = description.n_joints
        self.gravity = float(gravity)
        self.kinematics = SerialChainKinematics(description, capsules)
        self.dynamics = RigidBodyDynamics(self.kinematics, gravity)
        self.actuator = actuator
        self.friction = friction
        masses = description.masses if link_masses is None else torch.tensor(list(link_masses), dtype=torch.float64)
        self.register_buffer("link_masses", masses.clone())
        self.run_defaults: dict[str, Any] = dict(run_defaults or {})

    # --- the input: what the controller decides ---------------------------------------------------
    @property
    def u_max(self) -> torch.Tensor:
        """Per-joint input bound (n,) in :attr:`input_unit` (V or N m)."""
        return self.actuator.u_max

    @property
    def input_name(self) -> str:
        """``voltage`` or ``torque``."""
        return self.actuator.input_name

    @property
    def input_unit(self) -> str:
        return self.actuator.input_unit

    @property
    def input_symbol(self) -> str:
        return self.actuator.input_symbol

    @property
    def v_max(self) -> float:
        """The single input bound when every joint has the same one (the paper's 24 V); a scalar
        view of :attr:`u_max` for code written for one bound. Raises where the bounds differ."""
        u = self.u_max
        if not bool((u == u[0]).all()):
            raise RobotConfigError(f"robot.v_max: the input bounds differ per joint {u.tolist()}; use robot.u_max")
        return float(u[0])

    # --- DC-motor and friction constants by their former names (checkpoint signatures) ----------
    @property
    def gear_ratio(self) -> torch.Tensor:
        """(n,) R = θ/θ_m of a DC-motor arm."""
        return getattr(self.actuator, "gear_ratio")  # noqa: B009

    @property
    def motors(self) -> MotorParameters:
        """The :class:`~nnmpc.robot.actuators.MotorParameters` of a DC-motor arm."""
        return getattr(self.actuator, "motors")  # noqa: B009

    @property
    def viscous_friction(self) -> torch.Tensor:
        return self.friction.viscous

    @property
    def coulomb_friction(self) -> torch.Tensor:
        return self.friction.coulomb

    # --- orders of magnitude ------------------------------------------------------------------------
    def max_joint_torque(self) -> torch.Tensor:
        """Largest actuator torque at each joint (n,) N m, at zero speed and |u| = u_max (the stall
        torque K_T V_max / (R_a R) of a DC motor; the effort bound of a torque source)."""
        return self.actuator.max_joint_torque()

    def no_load_speed(self) -> torch.Tensor:
        """Steady joint speed at u_max with friction, no gravity (n,) rad/s (linearised Coulomb);
        ∞ where nothing damps the joint."""
        drive = self.max_joint_torque() - self.friction.coulomb
        damping = self.actuator.damping + self.friction.viscous
        return torch.where(damping > 0, drive / damping.clamp_min(1e-300), torch.full_like(drive, math.inf))

    # --- dynamics -------------------------------------------------------------------------------------
    def payload_terms(self, q: torch.Tensor, qd: torch.Tensor, payload: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """M_p (B, n, n) kg m², C_p (B, n) N m and G_p (B, n) N m of a point mass ``payload``
        (B,) kg at the end-effector point p (the tool frame's origin, fixed in the last link):

            M_p = m J_vᵀ J_v,   C_p = m J_vᵀ (J̇_v θ̇),   G_p = −m J_vᵀ g,

        J_v the point's Jacobian, column j = z_j × (p − o_j) (every joint moves it), and
        J̇_v θ̇ = Σ_j θ̇_j (ż_j × (p − o_j) + z_j × (ṗ − ȯ_j)) with ż_j = ω_j × z_j and ȯ_j the
        velocity of joint j's origin (moved by the joints before it). A point mass has no
        rotational inertia of its own; what it adds to the last link's COM and inertia
        (parallel axis) is exactly these terms (pinocchio's sum of inertias, in the tests)."""
        f = self.kinematics.frames(q)
        qd = qd.to(f.ee.dtype)
        z, o, p = f.axes, f.origins, f.ee  # (B, n, 3), (B, n, 3), (B, 3)
        jac = torch.linalg.cross(z, p[:, None] - o, dim=-1)  # (B, n, 3): column j of J_v
        zq = z * qd[..., None]
        omega = torch.cumsum(zq, 1)
        zdot = torch.linalg.cross(omega, z, dim=-1)
        n = self.n_joints
        strict = torch.tril(torch.ones(n, n, dtype=q.dtype, device=q.device), -1)  # joint i < j moves o_j
        rel = o[:, :, None] - o[:, None]  # o_j − o_i (B, j, i, 3)
        v_org = (torch.linalg.cross(z[:, None].expand(-1, n, -1, -1), rel, dim=-1)
                 * (strict[..., None] * qd[:, None, :, None])).sum(2)  # (B, n, 3)
        v_p = (jac * qd[..., None]).sum(1)  # (B, 3)
        bias = ((torch.linalg.cross(zdot, p[:, None] - o, dim=-1)
                 + torch.linalg.cross(z, v_p[:, None] - v_org, dim=-1)) * qd[..., None]).sum(1)  # (B, 3)
        m = payload.to(jac.dtype)
        mass_matrix = m[:, None, None] * (jac @ jac.transpose(1, 2))
        coriolis = m[:, None] * (jac @ bias[..., None])[..., 0]
        g = self.dynamics.gravity_vector.to(jac.dtype)
        gravity = -m[:, None] * (jac @ g)
        return mass_matrix, coriolis, gravity

    def joint_acceleration(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor,
                           masses: torch.Tensor | None = None,
                           motor_gain: torch.Tensor | None = None, *,
                           viscous_scale: torch.Tensor | None = None, coulomb: torch.Tensor | None = None,
                           armature_scale: torch.Tensor | None = None,
                           payload: torch.Tensor | None = None) -> torch.Tensor:
        """θ̈ (B, n) rad/s² (eq. [12] for the DC-motor arm).

        Args:
            q, qd: joint angles (B, n) rad and velocities (B, n) rad/s.
            u: actuator input (B, n) in :attr:`input_unit` (not clipped here; the plant clips).
            masses: per-instance link masses (B, n) kg; default: the robot's.
            motor_gain: per-instance factor on the actuator's input gain (the DC motor's torque
                constant, the torque source's torque) (B, n); default 1.
            viscous_scale, coulomb, armature_scale, payload: a plant that differs from its
                description (:class:`~nnmpc.robot.plant.PlantMismatch`): a factor on the viscous
                friction D_v (B, n), its own Coulomb friction D_d (B, n) N m, a factor on the
                reflected rotor inertia (B, n), a point mass at the end effector (B,) kg
                (:meth:`payload_terms`). None: as described. A robot with gravity compensation
                compensates its nominal links only: a payload is a load it does not know.
        """
        terms = self.dynamics.terms(q, qd, self.link_masses if masses is None else masses)
        if armature_scale is None:
            lhs = terms.mass_matrix + torch.diag(self.actuator.armature)
        else:
            lhs = terms.mass_matrix + torch.diag_embed((self.actuator.armature * armature_scale).expand_as(qd))
        rhs = (self.actuator.joint_torque(qd, u, motor_gain) - self.friction(qd, viscous_scale, coulomb)
               - terms.coriolis)
        if not self.actuator.gravity_compensation:
            rhs = rhs - terms.gravity
        elif masses is not None and not torch.equal(masses, self.link_masses.to(masses).expand_as(masses)):
            # the robot compensates its nominal gravity; the change of masses is a load it does not know
            rhs = rhs - terms.gravity + self.dynamics.gravity(q, self.link_masses)
        if payload is not None:
            m_p, c_p, g_p = self.payload_terms(q, qd, payload)
            lhs, rhs = lhs + m_p, rhs - c_p - g_p
        return spd_solve(lhs, rhs)

    def total_energy(self, q: torch.Tensor, qd: torch.Tensor, masses: torch.Tensor | None = None, *,
                     armature_scale: torch.Tensor | None = None,
                     payload: torch.Tensor | None = None) -> torch.Tensor:
        """Kinetic energy of links and rotors plus potential energy (B,), J.

        Rotor kinetic energy is ½ J θ̇² with J the reflected armature (½ J_m θ̇_m² for a DC motor),
        times ``armature_scale`` (B, n) where given; a ``payload`` (B,) kg at the end effector
        adds ½ m |ṗ|² − m gᵀp."""
        m = self.link_masses if masses is None else masses
        rotor = self.actuator.rotor_energy(qd) if armature_scale is None else (
            0.5 * (self.actuator.armature * armature_scale * qd**2).sum(-1))
        energy = self.dynamics.kinetic_energy(q, qd, m) + self.dynamics.potential_energy(q, m) + rotor
        if payload is not None:
            f = self.kinematics.frames(q)
            jac = torch.linalg.cross(f.axes, f.ee[:, None] - f.origins, dim=-1)
            v_p = (jac * qd[..., None].to(jac.dtype)).sum(1)
            g = self.dynamics.gravity_vector.to(jac.dtype)
            energy = energy + payload * (0.5 * (v_p * v_p).sum(-1) - (f.ee * g).sum(-1))
        return energy


def _merge(base: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
    """``given`` over ``base``; the mapping blocks (actuator of the same type, friction, limits)
    are merged key by key."""
    out = dict(base)
    for k, v in given.items():
        b = out.get(k)
        if (k in ("actuator", "friction", "limits") and isinstance(v, Mapping) and isinstance(b, Mapping)
                and v.get("type", b.get("type")) == b.get("type")):
            out[k] = {**b, **v}
        else:
            out[k] = v
    return out


def _checked_float(value: Any, key: str, check, allowed: str) -> float:
    """``value`` as a float if it is a finite number (not a bool) that passes ``check``; else a
    RobotConfigError naming ``robot.<key>`` and what is ``allowed``."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or not check(value):
        raise RobotConfigError(f"robot.{key}: must be {allowed}, got {value!r}")
    return float(value)


def _integer(value: Any, key: str, lo: int, hi: int | None = None) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo or (hi is not None and value > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"
        raise RobotConfigError(f"robot.{key}: must be {allowed}, got {value!r}")
    return value


def _with_limits(desc: SerialChainDescription, limits: Mapping[str, Any] | None) -> SerialChainDescription:
    if limits is None:
        return desc
    if not isinstance(limits, Mapping):
        raise RobotConfigError(f"robot.limits: expected a mapping of lower/upper/velocity/effort, got {limits!r}")
    check_keys(limits, ("lower", "upper", "velocity", "effort"), "robot.limits")
    urdf = {"lower": desc.lower, "upper": desc.upper, "velocity": desc.velocity_limits, "effort": desc.effort_limits}
    new: dict[str, list[float] | None] = {}
    for k, current in urdf.items():
        if limits.get(k) is None:
            new[k] = None
            continue
        vals = per_joint(limits[k], desc.joint_names, f"robot.limits.{k}", partial=True,
                         positive=k in ("velocity", "effort"), allow_inf=k in ("velocity", "effort"))
        new[k] = [c if v is None else v for v, c in zip(vals, current.tolist(), strict=True)]
    return desc.with_limits(new["lower"], new["upper"], new["velocity"], new["effort"])


def _friction(desc: SerialChainDescription, spec: Any) -> JointFriction:
    if not isinstance(spec, Mapping):
        raise RobotConfigError(f"robot.friction: expected a mapping {{D_v, D_d, smoothing}}, got {spec!r}")
    check_keys(spec, ("D_v", "D_d", "smoothing"), "robot.friction")
    names = desc.joint_names
    D_v = per_joint(spec.get("D_v", 0.0), names, "robot.friction.D_v", nonnegative=True)
    D_d = per_joint(spec.get("D_d", 0.0), names, "robot.friction.D_d", nonnegative=True)
    smoothing = _checked_float(spec.get("smoothing", 0.01), "friction.smoothing", lambda x: x > 0, "> 0 rad/s")
    return JointFriction(D_v, D_d, smoothing)


def _theta0(desc: SerialChainDescription, value: Any) -> list[float]:
    lo, hi = desc.lower.tolist(), desc.upper.tolist()
    if value is None:  # zero where the range allows it, else the middle of the range
        return [0.0 if a <= 0.0 <= b else 0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
    theta = per_joint(value, desc.joint_names, "robot.theta0")
    outside = [f"{n}={t} not in [{a}, {b}]" for n, t, a, b in zip(desc.joint_names, theta, lo, hi, strict=True)
               if not a <= t <= b]
    if outside:
        raise RobotConfigError(f"robot.theta0: outside the joint limits: {', '.join(outside)}")
    return theta


def build_robot(urdf: str | Path = "paper4dof", **keys: Any) -> ActuatedArm:
    """Build the actuated arm from robot config values (the ``robot`` Hydra group's ``_target_``).

    Args:
        urdf: a packaged robot (``paper4dof``, ``panda``, ``ur5``) or a URDF path.
        keys: the robot config (``conf/robot/*.yaml``):
            ``ee_link`` (null: the single leaf link); ``actuator`` ``{type: dc_motor | torque |
            dotted.Class, ...}`` (:mod:`nnmpc.robot.actuators`); ``friction`` ``{D_v, D_d,
            smoothing}``; ``capsules`` (``auto`` | ``chain`` | ``urdf`` | {urdf_link: [...]},
            :func:`~nnmpc.robot.collision.build_capsules`); ``link_radius`` m (chain capsules);
            ``gravity`` m/s²; ``link_masses`` (per link or {link: kg}; null: the URDF's);
            ``limits`` ``{lower, upper, velocity, effort}`` per joint (null: the URDF's; a
            mapping may name some joints); ``continuous_range`` [lo, hi] rad (default ±π);
            the run defaults ``sample_time`` s, ``horizon`` N_P, ``control_horizon`` N_C,
            ``theta0`` rad (null: 0 or the middle of each range).

    For a packaged robot the keys left out come from its ``conf/robot/NAME.yaml`` (so
    ``build_robot()`` is the paper's arm); a mapping block given for ``actuator`` (same type),
    ``friction`` or ``limits`` is merged into that file's. Other URDFs start from an ideal
    torque source bounded by the URDF's efforts, no friction, T = 0.1 s, N_P = 10, N_C = 3.
    Per-joint values may be a scalar, a list with one value per joint, or a mapping by name.

    Raises:
        RobotConfigError: naming the bad key, e.g. ``robot.actuator.gear_ratios``.
    """
    given = {k: to_plain(v) for k, v in keys.items()}
    check_keys(given, ROBOT_KEYS, "robot")
    cfg = _merge(_merge(GENERIC_DEFAULTS, packaged_robot_config(urdf) or {}), given)
    cr = cfg["continuous_range"]
    if cr is None:
        cr = (-math.pi, math.pi)
    elif not (isinstance(cr, Sequence) and len(cr) == 2 and all(isinstance(x, (int, float)) for x in cr)
              and cr[0] < cr[1]):
        raise RobotConfigError(f"robot.continuous_range: expected [lower, upper] rad with lower < upper, got {cr!r}")
    desc = load_description(urdf, cfg["ee_link"], continuous_range=(float(cr[0]), float(cr[1])))
    desc = _with_limits(desc, cfg["limits"])
    actuator = build_actuator(desc, cfg["actuator"])
    friction = _friction(desc, cfg["friction"])
    link_radius = _checked_float(cfg["link_radius"], "link_radius", lambda x: x >= 0, ">= 0 m")
    gravity = _checked_float(cfg["gravity"], "gravity", lambda x: True, "a finite number, m/s^2")
    capsules = build_capsules(desc, cfg["capsules"], link_radius)
    masses = None
    if cfg["link_masses"] is not None:
        masses = per_joint(cfg["link_masses"], desc.link_names, "robot.link_masses", nonnegative=True)
    horizon = _integer(cfg["horizon"], "horizon", 1)
    run = {
        "sample_time": _checked_float(cfg["sample_time"], "sample_time", lambda x: x > 0, "> 0 s"),
        "horizon": horizon,
        "control_horizon": _integer(cfg["control_horizon"], "control_horizon", 1, horizon),
        "theta0": _theta0(desc, cfg["theta0"]),
    }
    return ActuatedArm(desc, actuator, friction, capsules, gravity, masses, run)
