"""The plant in MuJoCo: an independent simulator with real contacts, joint limits and model mismatch.

The arm is a MuJoCo model either built from the robot's :class:`~nnmpc.robot.description.SerialChainDescription`
(the same lumped links as the built-in plant: fingers and other branches beyond the end effector held
as the robot config's ``ee_link`` says, ``package://`` meshes resolved, visuals dropped: only collision
geometry goes in) or read from the user's MJCF (``plant.mujoco.mjcf``), whose hinge joints are mapped
by name onto the robot config's joints. MuJoCo then does everything the built-in RK4 does itself:

- rigid-body dynamics (its CRBA and RNE), its own integrator and timestep (``integrator``,
  ``timestep``: several MuJoCo steps per RK4 substep of the built-in plant, so the plant's
  ``substep_theta`` nodes are MuJoCo states), the input u held over the period (zero-order hold);
- the actuator as one MuJoCo ``general`` actuator per joint with the robot's own motor equation,
  τ = k ⊙ g ⊙ u − b ⊙ θ̇ (:meth:`~nnmpc.robot.actuators.base.Actuator.joint_torque`: k the input gain,
  g the per-instance gain factor, b the DC motor's back-EMF and viscous damping), ``ctrlrange`` ±u_max;
  the rotor inertia as joint ``armature``; the robot's gravity compensation (an actuator with
  ``gravity_compensation``) as MuJoCo body ``gravcomp`` scaled so that it compensates the nominal
  masses, as the built-in plant's does;
- joint friction: the viscous D_v as joint ``damping``; the Coulomb term D_d as MuJoCo's dry joint
  friction ``frictionloss`` (a constraint, not the built-in plant's tanh: the two agree for D_d = 0);
- URDF joint limits as MuJoCo joint limits (``revolute`` joints; ``continuous`` ones unlimited);
- contacts: the arm's collision geometry (``collision: urdf``: the URDF's collision elements, meshes
  as MuJoCo's convex hulls, the robot's capsules for links without any; ``capsules``: the robot's
  capsules) against the scenario's obstacles as MuJoCo geoms: boxes at fixed positions, spheres as
  mocap bodies moved along their motions at every MuJoCo step. Contacts between parent and child
  links and between links that touch at the zero and ``theta0`` postures are excluded.

The plant's true parameters (:class:`~nnmpc.robot.backends.PlantParameters`: link masses, gain
factors, and the scenario's ``mismatch``: end-effector payload, viscous friction and armature
factors, Coulomb friction) go into each robot's model as they go into the built-in plant's
dynamics; the plant's joint stops are MuJoCo's joint limits here. On top of them, MuJoCo-only
mismatch knobs (``plant.mujoco``): ``payload`` {mass kg, offset m in the end-effector frame},
``armature`` kg m², ``damping`` N m s/rad and ``frictionloss`` N m per joint added to the robot's,
``link_mass_scale`` per link (inertias scale with it). Each may differ per robot (the campaign
draws them per robot, see :func:`nnmpc.sim.world.plant_options`). Payloads are point masses.

B robots are B MuJoCo states stepped by :class:`mujoco.rollout.Rollout` (its thread pool, kept
across periods, one ``MjData`` per thread), sharing one ``MjModel`` where their parameters are the same and on copies
where they differ. Per period and robot the backend reports the contacts (:attr:`MujocoBackend.contacts`).
"""

from __future__ import annotations

import copy
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.assets import resolve_uri
from nnmpc.robot.backends import PlantParameters
from nnmpc.robot.config import check_keys, per_joint, to_plain
from nnmpc.robot.errors import RobotConfigError

__all__ = ["INSTALL_HINT", "MujocoBackend", "MujocoOptions", "build_arm_xml", "mujoco_available"]

INSTALL_HINT = "pip install 'nnmpc[mujoco]' (or pip install 'mujoco>=4.1')"
KEYS = ("mjcf", "joint_names", "timestep", "integrator", "contacts", "limits", "collision", "threads",
        "payload", "armature", "damping", "frictionloss", "link_mass_scale")
INTEGRATORS = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}
#: where a sphere that has not appeared yet waits, m
PARKED = 1.0e3
#: kg m² added to the principal inertias of a link whose inertia tensor is singular (a slender rod,
#: the paper's arm): MuJoCo requires positive ones; it changes M(θ) by at most 3e-10 kg m²
INERTIA_FLOOR = 1e-10
#: contact filter bits: arm geoms collide with each other and with obstacles, obstacles not with each other
ARM_BITS, OBSTACLE_BITS = (1, 1), (2, 1)


def mujoco_available() -> bool:
    """Whether the ``mujoco`` package imports."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _import_mujoco():
    try:
        import mujoco
        import mujoco.rollout  # noqa: F401
    except ImportError as exc:
        raise RobotConfigError(f"plant.backend=mujoco: the mujoco package is not installed ({INSTALL_HINT})") from exc
    return mujoco


@dataclass(frozen=True)
class MujocoOptions:
    """One robot's ``plant.mujoco`` values, checked (see the module docstring).

    timestep: the largest MuJoCo step, s (the step used divides the plant's RK4 substep);
    integrator: ``implicitfast`` | ``implicit`` | ``rk4`` | ``euler``; contacts, limits: MuJoCo's
    contact and joint-limit constraints on/off; collision: ``urdf`` | ``capsules``; threads: rollout
    threads (null: min(B, CPUs)); payload_mass kg at payload_offset (3,) m in the end-effector frame;
    armature, damping, frictionloss (n,) added per joint; link_mass_scale (n,) per link.
    """

    mjcf: str | None = None
    joint_names: tuple[str, ...] | None = None
    timestep: float = 0.002
    integrator: str = "implicitfast"
    contacts: bool = True
    limits: bool = True
    collision: str = "urdf"
    threads: int | None = None
    payload_mass: float = 0.0
    payload_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    armature: tuple[float, ...] = ()
    damping: tuple[float, ...] = ()
    frictionloss: tuple[float, ...] = ()
    link_mass_scale: tuple[float, ...] = ()

    @classmethod
    def of(cls, values: Mapping[str, Any] | None, robot: ActuatedArm, key: str = "plant.mujoco") -> MujocoOptions:
        """Check ``values`` (a ``plant.mujoco`` mapping; None: the defaults) for ``robot``.

        Raises:
            RobotConfigError: an unknown key or a value out of range, naming ``key.<option>``.
        """
        v = dict(to_plain(values) or {})
        check_keys(v, KEYS, key)
        d = robot.description
        n = d.n_joints

        def number(name: str, default: float, check: Callable[[float], bool], allowed: str) -> float:
            x = v.get(name, default)
            if x is None:
                x = default
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x) or not check(x):
                raise RobotConfigError(f"{key}.{name}: must be {allowed}, got {x!r}")
            return float(x)

        def flag(name: str, default: bool) -> bool:
            x = v.get(name, default)
            if not isinstance(x, bool):
                raise RobotConfigError(f"{key}.{name}: must be true or false, got {x!r}")
            return x

        def joints(name: str, default: float, names: Sequence[str], **checks: bool) -> tuple[float, ...]:
            x = v.get(name)
            values = per_joint(default if x is None else x, names, f"{key}.{name}", partial=True, **checks)
            return tuple(default if a is None else float(a) for a in values)  # a mapping may name some

        integrator = str(v.get("integrator") or "implicitfast").lower()
        if integrator not in INTEGRATORS:
            raise RobotConfigError(f"{key}.integrator: {integrator!r} is not one of {', '.join(INTEGRATORS)}")
        collision = str(v.get("collision") or "urdf")
        if collision not in ("urdf", "capsules"):
            raise RobotConfigError(f"{key}.collision: {collision!r} is not one of urdf, capsules")
        threads = v.get("threads")
        if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or threads < 1):
            raise RobotConfigError(f"{key}.threads: must be null or an integer >= 1, got {threads!r}")
        payload = v.get("payload") or {}
        if not isinstance(payload, Mapping):
            raise RobotConfigError(f"{key}.payload: expected {{mass: kg, offset: [x, y, z] m}}, got {payload!r}")
        check_keys(payload, ("mass", "offset"), f"{key}.payload")
        mass = payload.get("mass", 0.0)
        if not isinstance(mass, (int, float)) or isinstance(mass, bool) or not math.isfinite(mass) or mass < 0:
            raise RobotConfigError(f"{key}.payload.mass: must be >= 0 kg, got {mass!r}")
        offset = payload.get("offset") or [0.0, 0.0, 0.0]
        if (not isinstance(offset, Sequence) or len(offset) != 3
                or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in offset)):
            raise RobotConfigError(f"{key}.payload.offset: expected [x, y, z] m, got {offset!r}")
        names = v.get("joint_names")
        if names is not None:
            if not isinstance(names, Sequence) or isinstance(names, str) or len(names) != n:
                raise RobotConfigError(f"{key}.joint_names: expected {n} MJCF joint names (one per robot joint "
                                       f"{list(d.joint_names)}), got {names!r}")
            names = tuple(str(s) for s in names)
        mjcf = v.get("mjcf")
        return cls(
            mjcf=None if mjcf is None else str(mjcf), joint_names=names,
            timestep=number("timestep", 0.002, lambda x: x > 0, "> 0 s"), integrator=integrator,
            contacts=flag("contacts", True), limits=flag("limits", True), collision=collision, threads=threads,
            payload_mass=float(mass), payload_offset=(float(offset[0]), float(offset[1]), float(offset[2])),
            armature=joints("armature", 0.0, d.joint_names, nonnegative=True),
            damping=joints("damping", 0.0, d.joint_names, nonnegative=True),
            frictionloss=joints("frictionloss", 0.0, d.joint_names, nonnegative=True),
            link_mass_scale=joints("link_mass_scale", 1.0, d.link_names, nonnegative=True),
        )

    def structure(self) -> tuple:
        """What the compiled model depends on (robots whose structures are equal share one model)."""
        return (self.mjcf, self.joint_names, self.timestep, self.integrator, self.contacts, self.limits,
                self.collision, self.payload_offset, self.armature, self.damping, self.frictionloss)


# --- the arm as MJCF ---------------------------------------------------------------------------------


def _fmt(x: Sequence[float] | np.ndarray) -> str:
    return " ".join(repr(float(c)) for c in np.asarray(x, dtype=np.float64).reshape(-1))


def _quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3) (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    out = np.asarray(q)
    return out / np.linalg.norm(out)


def _placed(el: ET.Element, T: np.ndarray) -> ET.Element:
    el.set("pos", _fmt(T[:3, 3]))
    if not np.allclose(T[:3, :3], np.eye(3), atol=0.0, rtol=0.0):
        el.set("quat", _fmt(_quat(T[:3, :3])))
    return el


def _geom_attrs(el: ET.Element, bits: tuple[int, int], group: int = 0) -> ET.Element:
    el.set("contype", str(bits[0]))
    el.set("conaffinity", str(bits[1]))
    el.set("group", str(group))
    return el


def build_arm_xml(robot: ActuatedArm, collision: str = "urdf") -> str:
    """MJCF of the arm from its description: one body per moving link (its lumped inertia), one
    hinge per joint (axis, URDF limits), the collision geometry (see the module docstring), the
    end-effector site ``ee``. Actuators, options and obstacles are added by :class:`MujocoBackend`."""
    d = robot.description
    root = ET.Element("mujoco", model=d.name or "arm")
    ET.SubElement(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    asset = ET.SubElement(root, "asset")
    world = ET.SubElement(root, "worldbody")
    meshes: dict[str, str] = {}
    directory = Path(d.urdf_path).parent

    def add_geoms(parent: ET.Element, link: int) -> None:
        shapes = [s for s in d.collision_shapes if s.link == link] if collision == "urdf" else []
        caps = robot.kinematics.capsules
        for s in shapes:
            g = ET.SubElement(parent, "geom")
            if s.kind == "box":
                g.set("type", "box")
                g.set("size", _fmt(np.asarray(s.size) / 2))
            elif s.kind == "sphere":
                g.set("type", "sphere")
                g.set("size", _fmt(s.size[:1]))
            elif s.kind == "cylinder":
                g.set("type", "cylinder")
                g.set("size", _fmt([s.size[0], s.size[1] / 2]))
            else:
                path = resolve_uri(s.filename or "", directory)
                if path is None:
                    raise RobotConfigError(f"plant.mujoco: mesh {s.filename!r} of link {s.urdf_link!r} not found")
                key = f"{path}|{_fmt(s.size)}"
                if key not in meshes:
                    meshes[key] = f"mesh{len(meshes)}"
                    ET.SubElement(asset, "mesh", name=meshes[key], file=str(path), scale=_fmt(s.size))
                g.set("type", "mesh")
                g.set("mesh", meshes[key])
            _geom_attrs(_placed(g, s.transform), ARM_BITS)
        if link >= 0 and not shapes:
            for c in range(len(caps)):
                if caps.links[c] != link:
                    continue
                a, b = caps.points[c]
                g = ET.SubElement(parent, "geom", size=_fmt([caps.radii[c]]))
                if np.linalg.norm(b - a) < 1e-9:
                    g.set("type", "sphere")
                    g.set("pos", _fmt(a))
                else:
                    g.set("type", "capsule")
                    g.set("fromto", _fmt(np.concatenate([a, b])))
                _geom_attrs(g, ARM_BITS)

    add_geoms(world, -1)
    parent = world
    for j in range(d.n_joints):
        T = (d.base @ d.joint_origins[0] if j == 0 else d.joint_origins[j]).numpy()
        body = _placed(ET.SubElement(parent, "body", name=f"link{j}"), T)
        I = d.inertias[j].numpy()
        if np.linalg.eigvalsh(I).min() < INERTIA_FLOOR:  # a slender rod: MuJoCo needs I > 0
            I = I + INERTIA_FLOOR * np.eye(3)
        m = float(d.masses[j])
        ET.SubElement(body, "inertial", pos=_fmt(d.coms[j].numpy()), mass=repr(max(m, 0.0)),
                      fullinertia=_fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
        joint = ET.SubElement(body, "joint", name=d.joint_names[j], type="hinge", axis=_fmt(d.axes[j].numpy()))
        if d.joint_types[j] == "revolute":
            joint.set("range", _fmt([float(d.lower[j]), float(d.upper[j])]))
        add_geoms(body, j)
        parent = body
    _placed(ET.SubElement(parent, "site", name="ee", size="0.005"), d.tool.numpy())
    return ET.tostring(root, encoding="unicode")


# --- the backend -------------------------------------------------------------------------------------


@dataclass
class _Scene:
    """The obstacles of B robots: box centres (B, K, 3) and half extents (B, K, 3) m, sphere radii
    (B, S) m and ``centers(times (P,)) -> (B, P, S, 3)`` m (NaN before a sphere appears); ``clock()``
    the plant's time at the start of the next period, s."""

    box_centers: np.ndarray
    box_halves: np.ndarray
    sphere_radii: np.ndarray
    centers: Callable[[np.ndarray], np.ndarray] | None = None
    clock: Callable[[], float] | None = None

    @staticmethod
    def empty(batch: int) -> _Scene:
        return _Scene(np.zeros((batch, 0, 3)), np.zeros((batch, 0, 3)), np.zeros((batch, 0)))


@dataclass
class _Compiled:
    """One compiled model and where its parts are."""

    model: Any
    qpos: np.ndarray  # (n,) qpos address of each robot joint
    qvel: np.ndarray  # (n,) dof address
    bodies: np.ndarray  # (n,) body id of each moving link (its mass is the link's)
    payload: int  # body id of the plant.mujoco payload
    ee_payload: int  # body id of the plant's payload (at the end effector)
    nominal_mass: np.ndarray  # (n,) the bodies' compiled masses
    nominal_inertia: np.ndarray  # (n, 3)
    n_obstacles: int
    state_size: int
    state_qpos: int  # offset of qpos in the rollout state
    state_qvel: int
    template: np.ndarray = field(default_factory=lambda: np.zeros(0))


class MujocoBackend:
    """B arms in MuJoCo behind the :class:`~nnmpc.robot.backends.PlantBackend` interface.

    Args:
        robot: the arm (nominal parameters).
        batch_size: B.
        options: one ``plant.mujoco`` mapping for all robots, or B of them (a campaign's draws).

    After each :meth:`advance`, :attr:`contacts` holds per robot (B,) arrays: ``obstacle`` (bool,
    an arm–obstacle contact at some MuJoCo step of the period), ``force`` (N, the largest
    arm–obstacle contact force of the period; 0 without), ``self`` (bool, an arm self-contact),
    ``point`` (B, 3) m (where the largest obstacle contact force acted; NaN without).

    Raises:
        RobotConfigError: mujoco not installed (with the install line), a bad option, an MJCF
            file that is missing or does not parse (naming it), joints that do not map.
    """

    name = "mujoco"

    def __init__(self, robot: ActuatedArm, batch_size: int = 1,
                 options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None):
        self._mj = _import_mujoco()
        self.robot = robot
        self.batch_size = int(batch_size)
        if options is None or isinstance(options, Mapping) or hasattr(options, "keys"):
            per_robot = [options] * self.batch_size
        else:
            per_robot = list(options)
            if len(per_robot) != self.batch_size:
                raise ValueError(f"plant.mujoco: {len(per_robot)} option sets for {self.batch_size} robots")
        self.options = [MujocoOptions.of(o, robot) for o in per_robot]  # type: ignore[arg-type]
        if len({(o.mjcf, o.joint_names, o.contacts, o.collision) for o in self.options}) > 1:
            raise RobotConfigError("plant.mujoco: mjcf, joint_names, contacts and collision must be the same for "
                                   "every robot of a campaign")
        self._arm_spec = self._load_arm(self.options[0])
        self.scene = _Scene.empty(self.batch_size)
        self._compiled: dict[tuple, _Compiled] = {}
        self._models: dict[tuple, Any] = {}
        self._datas: list[Any] = []
        self._pool: Any = None  # mujoco.rollout.Rollout: its thread pool, kept across periods
        self._cpus = os.cpu_count() or 1
        self.contacts: dict[str, np.ndarray] = {}
        self.last_step_count = 0
        self._h = float(robot.run_defaults.get("sample_time", 0.1)) / 10
        a = robot.actuator
        self._gain = a.input_gain.detach().cpu().numpy().astype(np.float64)
        self._nominal_masses = robot.link_masses.detach().cpu().numpy().astype(np.float64)
        self._compensation = bool(getattr(a, "gravity_compensation", False))
        f = robot.friction
        self._viscous = f.viscous.detach().cpu().numpy().astype(np.float64)
        self._coulomb = f.coulomb.detach().cpu().numpy().astype(np.float64)
        self._armature = a.armature.detach().cpu().numpy().astype(np.float64)
        self.model()  # a model that does not map or compile fails here, not at the first step

    # --- building ---------------------------------------------------------------------------------
    def _load_arm(self, o: MujocoOptions) -> str:
        """The arm's MJCF text (built from the description, or the user's file with its actuators and
        sensors removed); the user's file is parsed here so that a bad one fails at once."""
        mj = self._mj
        if o.mjcf is None:
            return build_arm_xml(self.robot, o.collision)
        path = Path(o.mjcf).expanduser()
        if not path.is_file():
            raise RobotConfigError(f"plant.mujoco.mjcf: {str(path)!r} is not a file")
        try:
            spec = mj.MjSpec.from_file(str(path.resolve()))
            spec.compile()
        except Exception as exc:  # mujoco raises ValueError with the parser's message
            raise RobotConfigError(f"plant.mujoco.mjcf: {str(path)!r} does not load in MuJoCo: {exc}") from exc
        return str(path.resolve())

    def _spec(self, o: MujocoOptions, box_halves: np.ndarray, radii: np.ndarray):
        """The MjSpec of one robot structure: the arm, its actuators, the options, the payload body,
        the obstacles and the contact sensors."""
        mj = self._mj
        d = self.robot.description
        if o.mjcf is None:
            spec = mj.MjSpec.from_string(self._arm_spec)
        else:
            spec = mj.MjSpec.from_file(self._arm_spec)
            for act in list(spec.actuators):
                spec.delete(act)
            for sen in list(spec.sensors):
                spec.delete(sen)
        names = o.joint_names or d.joint_names
        joints = {j.name: j for j in spec.joints}
        missing = [s for s in names if s not in joints]
        extra = [s for s in joints if s not in names]
        if missing or extra or len(joints) != d.n_joints:
            raise RobotConfigError(
                f"plant.mujoco: the model's joints {sorted(joints)} do not map onto the robot's {list(names)}"
                f" (missing: {missing}, not in the robot: {extra}); name them in plant.mujoco.joint_names, "
                "in the robot's joint order")
        for k, s in enumerate(names):
            jt = joints[s]
            if jt.type != mj.mjtJoint.mjJNT_HINGE:
                raise RobotConfigError(f"plant.mujoco: joint {s!r} is not a hinge joint")
            jt.armature = float(self.robot.actuator.armature[k]) + o.armature[k]
            jt.damping = [float(self.robot.friction.viscous[k]) + o.damping[k], 0.0, 0.0]
            jt.frictionloss = float(self.robot.friction.coulomb[k]) + o.frictionloss[k]
            if not o.limits:
                jt.limited = mj.mjtLimited.mjLIMITED_FALSE
        spec.option.timestep = self._timestep(o)
        spec.option.integrator = getattr(mj.mjtIntegrator, f"mjINT_{INTEGRATORS[o.integrator].upper()}")
        spec.option.gravity = [0.0, 0.0, -self.robot.gravity]
        if not o.contacts:
            spec.option.disableflags |= int(mj.mjtDisableBit.mjDSBL_CONTACT)
        if not o.limits:
            spec.option.disableflags |= int(mj.mjtDisableBit.mjDSBL_LIMIT)
        u_max = self.robot.u_max.detach().cpu().numpy()
        damping = self.robot.actuator.damping.detach().cpu().numpy()
        for k, s in enumerate(names):
            spec.add_actuator(name=f"u{k}", trntype=mj.mjtTrn.mjTRN_JOINT, target=s,
                              gainprm=[float(self._gain[k])] + [0.0] * 9,
                              biastype=mj.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, 0.0, -float(damping[k])] + [0.0] * 7,
                              ctrlrange=[-float(u_max[k]), float(u_max[k])], ctrllimited=mj.mjtLimited.mjLIMITED_TRUE)
        bodies = [joints[s].parent for s in names]
        if self._compensation:
            for b in bodies:
                b.gravcomp = 1.0
        tool = self.robot.description.tool.numpy()
        payload = bodies[-1].add_body(name="payload", pos=(tool[:3, :3] @ np.asarray(o.payload_offset)
                                                           + tool[:3, 3]).tolist())
        ee_payload = bodies[-1].add_body(name="ee_payload", pos=tool[:3, 3].tolist())
        for body in (payload, ee_payload):
            body.mass = 0.0
            body.ipos = [0.0, 0.0, 0.0]  # its centre of mass at its origin (the offset point, the end effector)
            body.inertia = [0.0, 0.0, 0.0]
            body.explicitinertial = True
        for k in range(box_halves.shape[0]):
            b = spec.worldbody.add_body(name=f"box{k}", mocap=True, pos=[PARKED, 0.0, 0.0])
            b.add_geom(name=f"box{k}", type=mj.mjtGeom.mjGEOM_BOX, size=box_halves[k].tolist(),
                       contype=OBSTACLE_BITS[0], conaffinity=OBSTACLE_BITS[1], rgba=[0.8, 0.3, 0.3, 1.0])
        for k in range(radii.shape[0]):
            b = spec.worldbody.add_body(name=f"sphere{k}", mocap=True, pos=[PARKED, 0.0, 0.0])
            b.add_geom(name=f"sphere{k}", type=mj.mjtGeom.mjGEOM_SPHERE, size=[float(radii[k]), 0.0, 0.0],
                       contype=OBSTACLE_BITS[0], conaffinity=OBSTACLE_BITS[1], rgba=[0.3, 0.3, 0.8, 1.0])
        first = bodies[0].name
        field_ = mj.mjtConDataField
        found_force_pos = sum(1 << int(f) for f in (field_.mjCONDATA_FOUND, field_.mjCONDATA_FORCE,
                                                    field_.mjCONDATA_POS))
        obstacles = [f"box{i}" for i in range(box_halves.shape[0])]
        obstacles += [f"sphere{i}" for i in range(radii.shape[0])]
        for k, obstacle in enumerate(obstacles):
            spec.add_sensor(name=f"contact{k}", type=mj.mjtSensor.mjSENS_CONTACT, objtype=mj.mjtObj.mjOBJ_XBODY,
                            objname=first, reftype=mj.mjtObj.mjOBJ_BODY, refname=obstacle,
                            intprm=[found_force_pos, 2, 1])
        found = 1 << int(mj.mjtConDataField.mjCONDATA_FOUND)
        spec.add_sensor(name="contact_all", type=mj.mjtSensor.mjSENS_CONTACT, objtype=mj.mjtObj.mjOBJ_XBODY,
                        objname=first, intprm=[found, 0, 1])
        return spec, names, [b.name for b in bodies]

    def _timestep(self, o: MujocoOptions) -> float:
        """The MuJoCo step: the plant's RK4 substep h split into ⌈h / timestep⌉ equal steps."""
        h = self._h
        return h / math.ceil(h / o.timestep - 1e-9)

    def _compile(self, o: MujocoOptions, box_halves: np.ndarray, radii: np.ndarray) -> _Compiled:
        key = (o.structure(), box_halves.tobytes(), radii.tobytes(), self._h)
        if key in self._compiled:
            return self._compiled[key]
        mj = self._mj
        spec, names, bodies = self._spec(o, box_halves, radii)
        try:
            model = spec.compile()
        except ValueError as exc:
            where = o.mjcf or self.robot.description.urdf_path
            raise RobotConfigError(f"plant.mujoco: the model from {where!r} does not compile in MuJoCo: {exc}") from exc
        self._exclude_touching(spec, model, names, bodies)
        model = spec.compile()
        jid = [mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, s) for s in names]
        bid = np.array([mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, s) for s in bodies])
        full = mj.mjtState.mjSTATE_FULLPHYSICS
        c = _Compiled(model, np.array([model.jnt_qposadr[j] for j in jid]),
                      np.array([model.jnt_dofadr[j] for j in jid]),
                      bid, mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, "payload"),
                      mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, "ee_payload"), model.body_mass[bid].copy(),
                      model.body_inertia[bid].copy(), box_halves.shape[0] + radii.shape[0],
                      mj.mj_stateSize(model, full), mj.mj_stateSize(model, mj.mjtState.mjSTATE_TIME),
                      mj.mj_stateSize(model, mj.mjtState.mjSTATE_TIME) + model.nq)
        data = mj.MjData(model)
        c.template = np.empty(c.state_size)
        mj.mj_getState(model, data, c.template, full)
        self._compiled[key] = c
        return c

    def _exclude_touching(self, spec, model, names: Sequence[str], bodies: Sequence[str]) -> None:
        """Exclude self-contacts of body pairs that touch at the zero posture and at ``theta0``
        (the collision shapes of neighbouring links overlap by construction), and of the first link
        with the world."""
        mj = self._mj
        data = mj.MjData(model)
        pairs = {("world", bodies[0])}
        jid = [mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, s) for s in names]
        theta0 = self.robot.run_defaults.get("theta0", [0.0] * len(names))
        arm = {mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, b) for b in bodies}
        for posture in (np.zeros(len(names)), np.asarray(theta0, dtype=np.float64)):
            data.qpos[[model.jnt_qposadr[j] for j in jid]] = posture
            mj.mj_forward(model, data)
            for i in range(data.ncon):
                b1 = model.geom_bodyid[data.contact.geom1[i]]
                b2 = model.geom_bodyid[data.contact.geom2[i]]
                if (model.geom_contype[data.contact.geom1[i]] == OBSTACLE_BITS[0]
                        or model.geom_contype[data.contact.geom2[i]] == OBSTACLE_BITS[0]):
                    continue
                if b1 in arm or b2 in arm:
                    pairs.add((model.body(b1).name, model.body(b2).name))
        for b1, b2 in sorted(pairs):
            spec.add_exclude(bodyname1=b1, bodyname2=b2)

    # --- the world's hook ---------------------------------------------------------------------------
    def set_obstacles(self, box_centers: np.ndarray, box_halves: np.ndarray, sphere_radii: np.ndarray,
                      sphere_centers: Callable[[np.ndarray], np.ndarray] | None = None,
                      clock: Callable[[], float] | None = None) -> None:
        """The scenario's obstacles as MuJoCo geoms (called by the world once, before the first step).

        Args:
            box_centers, box_halves: (B, K, 3) m (or (K, 3) for all robots).
            sphere_radii: (B, S) m (or (S,)).
            sphere_centers: times (P,) s → sphere centres (B, P, S, 3) m, NaN before a sphere appears.
            clock: the plant's time now, s (the start of the next period).
        """
        b = self.batch_size

        def per_robot(x: np.ndarray, dims: int) -> np.ndarray:
            x = np.asarray(x, dtype=np.float64)
            return np.broadcast_to(x, (b, *x.shape[-dims:])).copy() if x.ndim == dims else x

        self.scene = _Scene(per_robot(box_centers, 2), per_robot(box_halves, 2), per_robot(sphere_radii, 1),
                            sphere_centers, clock)

    # --- stepping -----------------------------------------------------------------------------------
    def _robot_models(self, params: PlantParameters) -> tuple[list[Any], list[_Compiled]]:
        """Each robot's compiled structure and its model with the robot's true parameters: the
        plant's (masses, gains, friction and armature factors, Coulomb friction, end-effector
        payload) and its ``plant.mujoco`` knobs (robots with equal values share one model)."""
        mj = self._mj
        s = self.scene

        def rows(x: torch.Tensor | None, default: np.ndarray) -> np.ndarray:
            B = self.batch_size
            if x is None:
                return np.broadcast_to(default, (B, *default.shape))
            return x.detach().cpu().numpy().astype(np.float64).reshape(B, *default.shape)

        n = self.robot.n_joints
        ones = np.ones(n)
        masses = rows(params.masses, ones)
        gain = rows(params.gain, ones)
        viscous = rows(params.viscous_scale, ones) * self._viscous
        coulomb = rows(params.coulomb, self._coulomb)
        armature = rows(params.armature_scale, ones) * self._armature
        payload = rows(params.payload, np.zeros(()))
        models: list[Any] = []
        structures: list[_Compiled] = []
        used: dict[tuple, Any] = {}
        for b, o in enumerate(self.options):
            c = self._compile(o, s.box_halves[b], s.sphere_radii[b])
            # the model's own link masses (the description's, or the user's MJCF's) times the plant's
            # change of each link's mass and the knob's factor
            change = np.divide(masses[b], self._nominal_masses, out=np.ones(n), where=self._nominal_masses > 0)
            true = c.nominal_mass * change * np.asarray(o.link_mass_scale)
            dof = np.stack([armature[b] + np.asarray(o.armature), viscous[b] + np.asarray(o.damping),
                            coulomb[b] + np.asarray(o.frictionloss)])
            key = (id(c), true.tobytes(), gain[b].tobytes(), dof.tobytes(), float(payload[b]), o.payload_mass)
            model = used.get(key)
            if model is None:
                model = self._models.get(key)
            if model is None:
                model = copy.copy(c.model)
                ratio = np.divide(true, c.nominal_mass, out=np.ones_like(true), where=c.nominal_mass > 0)
                model.body_mass[c.bodies] = true
                model.body_inertia[c.bodies] = c.nominal_inertia * ratio[:, None]
                if self._compensation:
                    model.body_gravcomp[c.bodies] = np.divide(c.nominal_mass, true, out=np.zeros_like(true),
                                                              where=true > 0)
                model.actuator_gainprm[:, 0] = self._gain * gain[b]
                model.dof_armature[c.qvel], model.dof_damping[c.qvel], model.dof_frictionloss[c.qvel] = dof
                model.body_mass[c.payload] = o.payload_mass  # point masses (no rotational inertia)
                model.body_mass[c.ee_payload] = float(payload[b])
                mj.mj_setConst(model, mj.MjData(model))
            used[key] = model
            models.append(model)
            structures.append(c)
        self._models = used
        return models, structures

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, params: PlantParameters,
                h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One period (``substeps`` × h s) of MuJoCo steps with u (B, n) held and the true
        parameters ``params`` (its joint stops are MuJoCo's joint limits here); returns q, q̇ (B, n)
        after it and the angles at the RK4 node times (B, substeps + 1, n)."""
        mj = self._mj
        from mujoco import rollout

        self._h = float(h)
        Q = q.detach().cpu().numpy().astype(np.float64)
        V = qd.detach().cpu().numpy().astype(np.float64)
        U = u.detach().cpu().numpy().astype(np.float64)
        models, structures = self._robot_models(params)
        c = structures[0]
        per_node = int(round(h / models[0].opt.timestep))
        nstep = per_node * substeps
        B, n = Q.shape
        state0 = np.stack([s.template for s in structures])
        for b, st in enumerate(structures):
            state0[b, st.state_qpos + st.qpos] = Q[b]
            state0[b, st.state_qvel + st.qvel] = V[b]
        s = self.scene
        n_box, n_sph = s.box_centers.shape[1], s.sphere_radii.shape[1]
        nmocap = n_box + n_sph
        control = np.zeros((B, nstep, c.model.nu + 3 * nmocap))
        control[:, :, : c.model.nu] = U[:, None, :]
        if nmocap:
            mocap = control[:, :, c.model.nu:].reshape(B, nstep, nmocap, 3)
            mocap[:, :, :n_box] = s.box_centers[:, None]
            if n_sph:
                t0 = s.clock() if s.clock is not None else 0.0
                times = t0 + np.arange(nstep) * models[0].opt.timestep
                if s.centers is not None:
                    centers = s.centers(times)  # (B, P, S, 3)
                    mocap[:, :, n_box:] = np.where(np.isnan(centers), PARKED, centers)
                else:
                    mocap[:, :, n_box:] = PARKED
        spec = int(mj.mjtState.mjSTATE_CTRL | (mj.mjtState.mjSTATE_MOCAP_POS if nmocap else 0))
        threads = self.options[0].threads or min(B, self._cpus)
        if self._pool is None or self._pool.nthread != (threads if threads > 1 else 0):
            self._pool = rollout.Rollout(nthread=threads if threads > 1 else 0)
        while len(self._datas) < threads:
            self._datas.append(mj.MjData(c.model))
        state = np.empty((B, nstep, c.state_size))
        sensor = np.empty((B, nstep, c.model.nsensordata))
        self._pool.rollout(models, self._datas[:threads], state0, control, control_spec=spec, skip_checks=True,
                           nstep=nstep, state=state, sensordata=sensor,
                           chunk_size=max(1, B // (10 * threads)))
        self.last_step_count = nstep
        qpos = state[:, :, c.state_qpos + c.qpos]  # (B, nstep, n)
        qvel = state[:, :, c.state_qvel + c.qvel]
        nodes = np.concatenate([Q[:, None], qpos[:, per_node - 1 :: per_node]], axis=1)
        self._contacts(sensor, c.n_obstacles)

        def back(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x)).to(dtype=q.dtype, device=q.device)

        return back(qpos[:, -1]), back(qvel[:, -1]), back(nodes)

    def _contacts(self, sensor: np.ndarray, n_obstacles: int) -> None:
        """Per robot, the period's contacts from the sensors (B, nstep, 7 K + 1)."""
        B = sensor.shape[0]
        obstacle = sensor[:, :, : 7 * n_obstacles].reshape(B, sensor.shape[1], n_obstacles, 7)
        found = obstacle[..., 0]
        force = np.linalg.norm(obstacle[..., 1:4], axis=-1) * (found > 0)
        self_found = sensor[:, :, 7 * n_obstacles] - found.sum(-1)
        point = np.full((B, 3), np.nan)
        peak = np.zeros(B)
        if n_obstacles:
            flat = force.reshape(B, -1)
            i = flat.argmax(-1)
            peak = flat[np.arange(B), i]
            pos = obstacle[..., 4:7].reshape(B, -1, 3)[np.arange(B), i]
            point = np.where((peak > 0)[:, None], pos, np.nan)
        self.contacts = {"obstacle": np.asarray((found > 0).any(axis=(1, 2))), "force": peak,
                         "self": np.asarray((self_found > 0).any(1)), "point": point}

    # --- for tests and benchmarks ---------------------------------------------------------------------
    def model(self, robot: int = 0, h: float | None = None):
        """Robot ``robot``'s MjModel (nominal masses and gains) for an RK4 substep h s."""
        if h is not None:
            self._h = float(h)
        o = self.options[robot]
        return self._compile(o, self.scene.box_halves[robot], self.scene.sphere_radii[robot]).model
