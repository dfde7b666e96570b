"""Scenarios: what the world does during a run (docs/model.md#scenarios).

A :class:`Scenario` answers, for any time t: where the EE should be (a desired path known in
advance, or a moving target the controller must forecast), where every obstacle is, and what
happens to the robot (a link mass change). It also knows the measurement faults of the run
(noise, dropouts). The five paper scenarios are ``conf/scenario/*.yaml``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from nnmpc.errors import ConfigError
from nnmpc.params import ANGLES, Annotated, bad, block, check_fields, finite, ge, gt, is_number, plain
from nnmpc.robot.plant import PlantMismatch
from nnmpc.scenarios.families import generator, is_distribution
from nnmpc.scenarios.motions import Motion, PaperSphere, PaperTarget, Static, make_motion
from nnmpc.scenarios.trajectories import (
    Box,
    rectangle_duration,
    rectangle_path,
)

REFERENCES = ("point", "rectangle", "target", "paper_target")
#: the ranges of ``scenario.reference``'s numbers (a rectangle's)
REFERENCE_KEYS = block(speed=gt(0, "m/s"), hold=ge(0, "s"), laps=gt(0))
#: the ranges of ``scenario.faults``' numbers (the event times are checked on the sample grid,
#: :mod:`nnmpc.validation.events`)
FAULT_KEYS = block(joint_noise_std=ge(0, "rad"))


class ScenarioConfigError(ConfigError):
    """A scenario value is out of range; the message names the key."""


def scenario_float(key: str, value: object, allowed: str = "a finite number") -> float:
    """``value`` as a finite float; else a ScenarioConfigError naming ``key`` and what is ``allowed``."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(value, bool) or not math.isfinite(x):
        raise ScenarioConfigError(f"{key}={value!r} is invalid: allowed {allowed}")
    return x


def _seq(key: str, value: object, allowed: str) -> Sequence[object]:
    if value is None:
        return ()
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ScenarioConfigError(f"{key}={value!r} is invalid: allowed {allowed}")
    return value


def _windows(key: str, value: object) -> tuple[tuple[float, float], ...]:
    allowed = "[start, end) with 0 <= start < end, s"
    out = []
    for i, w in enumerate(_seq(key, value, "a list of [start, end) windows, s")):
        pair = _seq(f"{key}[{i}]", w, allowed)
        if len(pair) != 2:
            raise ScenarioConfigError(f"{key}[{i}]={plain(w)!r} is invalid: allowed {allowed}")
        a, b = (scenario_float(f"{key}[{i}]", x, allowed) for x in pair)
        if not 0 <= a < b:
            raise ScenarioConfigError(f"{key}[{i}]={[a, b]!r} is invalid: allowed {allowed}")
        out.append((a, b))
    return tuple(out)


def _joint_event(key: str, value: object, n_joints: int, extra: str, extra_default: float,
                 extra_allowed: str) -> dict[str, float] | None:
    """A {time, joint, <extra>} fault with a finite time >= 0 and a joint in 1..n_joints."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ScenarioConfigError(f"{key}={value!r} is invalid: allowed "
                                  f"{{time: s, joint: 1..{n_joints}, {extra}: ...}}")
    unknown = [k for k in value if k not in ("time", "joint", extra)]
    if unknown:
        raise ScenarioConfigError(f"{key}: unknown key(s) {unknown}: allowed {['time', 'joint', extra]}")
    t = scenario_float(f"{key}.time", value.get("time"), "a time >= 0 s")
    if t < 0:
        raise ScenarioConfigError(f"{key}.time={t!r} is invalid: allowed a time >= 0 s")
    joint = value.get("joint", 1)
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= n_joints:
        raise ScenarioConfigError(f"{key}.joint={joint!r} is invalid: allowed an integer in 1..{n_joints}")
    amount = scenario_float(f"{key}.{extra}", value.get(extra, extra_default), extra_allowed)
    return {"time": t, "joint": joint, extra: amount}


@dataclass(frozen=True)
class MovingSphere:
    """A sphere obstacle whose centre follows ``motion`` (:mod:`nnmpc.scenarios.motions`); it
    exists from ``appear_at`` s."""

    name: str
    radius: float
    motion: Motion
    appear_at: float = 0.0

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Centre (*t.shape, 3) m at time(s) t s."""
        return self.motion.position(t)


def sphere_motion(key: str, s: Mapping[str, object]) -> Motion:
    """A sphere's motion: a ``{kind: ...}`` mapping, or the short forms ``motion: paper_sphere``
    (with ``t0``) and ``motion: static`` (with ``center``)."""
    spec = s.get("motion", "paper_sphere")
    if isinstance(spec, Mapping):
        return make_motion(spec, f"{key}.motion")
    if spec == "paper_sphere":
        return PaperSphere(scenario_float(f"{key}.t0", s.get("t0", 10.0)), key=key)
    if spec == "static":
        return Static(s.get("center", (0.0, 0.0, 0.0)), key=key)  # type: ignore[arg-type]
    return make_motion(str(spec), f"{key}.motion")


@dataclass(frozen=True)
class MassChange:
    """At ``time`` s the true mass of ``link`` (1-based) grows by ``delta`` kg."""

    time: float
    link: int
    delta: float


@dataclass(frozen=True)
class Faults:
    """Measurement and actuator faults (default: none).

    joint_noise_std: σ of Gaussian noise on measured joint angles, rad.
    joint_dropout: samples [start, end) s during which the joint measurement is NaN (list of pairs).
    obstacle_dropout: samples [start, end) s during which moving objects are not measured.
    motor_gain_loss: {time, joint, factor}: one motor's torque constant scaled from ``time`` on.
    joint_spike: {time, joint, value}: at that sample the joint's measurement is off by ``value`` rad
        (or NaN-free garbage: an outlier the adaptation must not learn from).
    solver_fault_at: times (s) at which the NMPC problem is poisoned with NaN (the solver must
        fall back to its shifted previous plan).
    """

    joint_noise_std: float = 0.0
    joint_dropout: tuple[tuple[float, float], ...] = ()
    obstacle_dropout: tuple[tuple[float, float], ...] = ()
    motor_gain_loss: Mapping[str, float] | None = None
    joint_spike: Mapping[str, float] | None = None
    solver_fault_at: tuple[float, ...] = ()


def _offset(ref: Mapping[str, object]) -> np.ndarray:
    """The reference's ``offset`` (3,) m (zero when absent)."""
    allowed = "3 numbers [dx, dy, dz], m"
    value = ref.get("offset")
    if value is None:
        return np.zeros(3)
    out = np.asarray([scenario_float("scenario.reference.offset", x, allowed)
                      for x in _seq("scenario.reference.offset", value, allowed)], dtype=np.float64)
    if out.shape != (3,):
        raise ScenarioConfigError(f"scenario.reference.offset={plain(value)!r} is invalid: allowed {allowed}")
    return out


def _refuse_distributions(scenario: Scenario) -> None:
    """A distribution left in a scenario's values: it was not drawn (see the module docstring)."""

    def walk(value: object, key: str) -> None:
        if is_distribution(value):
            raise ScenarioConfigError(f"{key}={plain(value)!r} is a distribution: a scenario family is drawn "
                                      "per robot first (nnmpc.scenarios.families.draw; the runner does it)")
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(v, f"{key}.{k}")
        elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
            for i, v in enumerate(value):
                walk(v, f"{key}[{i}]")

    for name in scenario.__dataclass_fields__:
        walk(getattr(scenario, name), f"scenario.{name}")


def _in_windows(t: float, windows: Sequence[Sequence[float]]) -> bool:
    return any(a <= t < b for a, b in windows)


@dataclass
class Scenario:
    """One experiment's world.

    Args:
        name: scenario name (``reach``, ``rectangle_static``, ...).
        duration: run length, s.
        reference: ``{kind: point, point: [x, y, z]}``, ``{kind: rectangle, corners, hold, speed,
            laps}``, or a moving target the controller must forecast: ``{kind: target, motion:
            {kind: ..., ...}}`` (:mod:`nnmpc.scenarios.motions`) or ``{kind: paper_target}``
            ([52]–[53]). A point or rectangle may have ``offset: [dx, dy, dz]`` m, a translation
            of the whole path (its placement, drawn per robot in a campaign).
        boxes: {name: {center: [3], side: float or [3]}} static axis-aligned boxes.
        spheres: {name: {radius, motion, t0, center, appear_at}} moving (or static) spheres.
        theta0: initial joint angles, rad.
        mass_change: {time, link, delta} or None.
        mass_delta: overrides ``mass_change.delta`` (``scenario.mass_delta=20``).
        capture_radius, capture_hold: S3's catch criterion (D_P < radius for hold s).
        faults: see :class:`Faults`.
        mismatch: how this robot's plant differs from the description its models were pretrained
            on, ``{payload, viscous_scale, coulomb, armature_scale, pickup: {time, mass}}``
            (:class:`~nnmpc.robot.plant.PlantMismatch`; each value may be drawn per robot); None:
            the plant is the description.
        seed, robot: the measurement noise of robot ``robot`` of a campaign is drawn from its own
            stream, seeded by (seed, robot) (:func:`nnmpc.scenarios.families.generator`).

    Every value is a plain number here: a scenario family's distributions
    (:mod:`nnmpc.scenarios.families`) are drawn per robot before the scenario is built.
    """

    name: str
    duration: Annotated[float, gt(0, "s")]
    reference: Annotated[Mapping[str, object], REFERENCE_KEYS]
    theta0: Annotated[Sequence[float], ANGLES]
    boxes: Mapping[str, Mapping[str, object]] = field(default_factory=dict)
    spheres: Mapping[str, Mapping[str, object]] = field(default_factory=dict)
    mass_change: Mapping[str, float] | None = None
    mass_delta: Annotated[float | None, finite("a finite number of kg (or null)")] = None
    capture_radius: Annotated[float, gt(0, "m")] = 0.03
    capture_hold: Annotated[float, ge(0, "s")] = 5.0
    faults: Annotated[Mapping[str, object] | None, FAULT_KEYS] = None
    mismatch: Mapping[str, object] | None = None
    seed: int = 0
    robot: int = 0

    def __post_init__(self) -> None:
        _refuse_distributions(self)
        check_fields(self, "scenario.", ScenarioConfigError)
        self.theta0 = tuple(float(x) for x in self.theta0)
        self._reference(dict(self.reference))
        self._obstacles()
        self._mass_change()
        self.plant_mismatch = PlantMismatch.from_config(
            None if self.mismatch is None else dict(self.mismatch), "scenario.mismatch", len(self.theta0))
        pickup = self.plant_mismatch.pickup
        if pickup is not None and not pickup.time < self.duration:
            raise ScenarioConfigError(f"scenario.mismatch.pickup.time={pickup.time!r} is invalid: allowed "
                                      f"[0, duration={self.duration}) s")
        self.fault = self._faults(dict(self.faults or {}))
        self._rng = generator(int(self.seed), int(self.robot), "measurement_noise")

    def _reference(self, ref: dict[str, object]) -> None:
        """The desired path (a point, a rectangle) or the target's motion."""
        kind = ref.get("kind")
        if kind not in REFERENCES:
            raise ScenarioConfigError(f"scenario.reference.kind={kind!r} is invalid: allowed one of {list(REFERENCES)}")
        self.reference_kind = str(kind)
        if kind == "point":
            point = _seq("scenario.reference.point", ref.get("point"), "3 numbers [x, y, z], m")
            self.point = np.asarray([scenario_float("scenario.reference.point", x, "3 numbers [x, y, z], m")
                                     for x in point], dtype=np.float64)
            if self.point.shape != (3,):
                raise ScenarioConfigError(f"scenario.reference.point={ref.get('point')!r}: expected 3 numbers, m")
            self.point = self.point + _offset(ref)
        elif kind == "rectangle":
            self.corners = np.asarray(ref["corners"], dtype=np.float64)
            self.hold = float(ref.get("hold", 10.0))  # type: ignore[arg-type]
            self.speed = float(ref.get("speed", 0.04))  # type: ignore[arg-type]
            self.laps = float(ref.get("laps", 2))  # type: ignore[arg-type]
            if self.corners.ndim != 2 or self.corners.shape[1] != 3 or self.corners.shape[0] < 2:
                raise ScenarioConfigError("scenario.reference.corners: expected a list of >= 2 points [x, y, z]")
            self.corners = self.corners + _offset(ref)
        elif kind == "target":
            if ref.get("motion") is None:
                raise ScenarioConfigError("scenario.reference.motion: a moving target needs a motion {kind: ...}")
            self.target_motion: Motion = make_motion(ref["motion"], "scenario.reference.motion")  # type: ignore[arg-type]
        else:
            self.target_motion = PaperTarget()

    def _obstacles(self) -> None:
        """The static boxes and the (moving) spheres."""
        self.box_list: list[tuple[str, Box]] = []
        for name, b in dict(self.boxes).items():
            side = b.get("side")
            sides: list[Any] = list(side) if isinstance(side, Sequence) else [side]
            if not (sides and all(is_number(x) and x > 0 for x in sides)):
                raise ScenarioConfigError(bad(f"scenario.boxes.{name}.side", side, "> 0 m"))
            try:
                self.box_list.append((name, Box(center=tuple(b["center"]), side=side)))  # type: ignore[arg-type]
            except (KeyError, ValueError, TypeError) as exc:
                raise ScenarioConfigError(f"scenario.boxes.{name}: {exc}") from exc
        self.sphere_list: list[MovingSphere] = []
        for name, s in dict(self.spheres).items():
            radius = scenario_float(f"scenario.spheres.{name}.radius", s.get("radius", 0.1), "> 0 m")
            if not radius > 0:
                raise ScenarioConfigError(f"scenario.spheres.{name}.radius={radius!r} is invalid: allowed > 0 m")
            motion = sphere_motion(f"scenario.spheres.{name}", s)
            appear = scenario_float(f"scenario.spheres.{name}.appear_at", s.get("appear_at", 0.0), "a time >= 0 s")
            self.sphere_list.append(MovingSphere(name, radius, motion, appear))

    def _mass_change(self) -> None:
        """The link mass change (S4), ``mass_delta`` overriding its delta."""
        self.mass_event: MassChange | None = None
        if self.mass_change is not None:
            mc = dict(self.mass_change)
            delta = (scenario_float("scenario.mass_change.delta", mc.get("delta"), "a finite number of kg")
                     if self.mass_delta is None else scenario_float("scenario.mass_delta", self.mass_delta,
                                                              "a finite number of kg"))
            t_change = scenario_float("scenario.mass_change.time", mc.get("time"), "a time >= 0 s")
            link = mc.get("link")
            if isinstance(link, bool) or not isinstance(link, int) or not 1 <= link <= len(self.theta0):
                raise ScenarioConfigError(f"scenario.mass_change.link={link!r} is invalid: allowed an integer in "
                                          f"1..{len(self.theta0)} (the link whose mass changes)")
            self.mass_event = MassChange(t_change, link, delta)

    def _faults(self, f: dict[str, object]) -> Faults:
        """The measurement and actuator faults (their times are checked on the sample grid,
        :mod:`nnmpc.scenarios.grid`)."""
        unknown = [k for k in f if k not in Faults.__dataclass_fields__]
        if unknown:
            raise ScenarioConfigError(f"scenario.faults: unknown key(s) {unknown}: allowed "
                                      f"{list(Faults.__dataclass_fields__)}")
        f_any: dict[str, Any] = f
        n = len(self.theta0)
        noise = scenario_float("scenario.faults.joint_noise_std", f_any.get("joint_noise_std", 0.0) or 0.0, ">= 0 rad")
        times = _seq("scenario.faults.solver_fault_at", f_any.get("solver_fault_at"), "a list of times, s")
        fault = Faults(
            joint_noise_std=noise,
            joint_dropout=_windows("scenario.faults.joint_dropout", f_any.get("joint_dropout")),
            obstacle_dropout=_windows("scenario.faults.obstacle_dropout", f_any.get("obstacle_dropout")),
            motor_gain_loss=_joint_event("scenario.faults.motor_gain_loss", f_any.get("motor_gain_loss"), n,
                                         "factor", 0.5, ">= 0 (a gain factor)"),
            joint_spike=_joint_event("scenario.faults.joint_spike", f_any.get("joint_spike"), n, "value", 1.0e3,
                                     "a finite number of rad"),
            solver_fault_at=tuple(scenario_float(f"scenario.faults.solver_fault_at[{i}]", x, "a time >= 0 s")
                                  for i, x in enumerate(times)),
        )
        gl = fault.motor_gain_loss
        if gl is not None and gl["factor"] < 0:
            raise ScenarioConfigError(bad("scenario.faults.motor_gain_loss.factor", gl["factor"],
                                          ">= 0 (a gain factor)"))
        return fault

    # --- the reference -------------------------------------------------------------------------
    @property
    def target_is_moving_object(self) -> bool:
        """True when the reference is a target the controller must measure and forecast (S3)."""
        return self.reference_kind in ("target", "paper_target")

    @property
    def hold_time(self) -> float:
        """End of the initial hold (tracking metrics are taken after it)."""
        return self.hold if self.reference_kind == "rectangle" else 0.0

    def reference_at(self, t: np.ndarray | float) -> np.ndarray:
        """Desired EE point or true target position at time(s) t: (..., 3) m."""
        t = np.asarray(t, dtype=np.float64)
        if self.reference_kind == "point":
            return np.broadcast_to(self.point, (*t.shape, 3)).copy()
        if self.reference_kind == "rectangle":
            tt = torch.as_tensor(t, dtype=torch.float64)
            return rectangle_path(tt, torch.as_tensor(self.corners), hold=self.hold, speed=self.speed,
                                  laps=self.laps).numpy()
        return self.target_motion.position(t)

    def desired_path_points(self, samples: int = 400) -> np.ndarray:
        """The whole reference as a polyline (P, 3), for display."""
        if self.reference_kind == "rectangle":
            end = rectangle_duration(torch.as_tensor(self.corners), hold=self.hold, speed=self.speed,
                                     laps=self.laps)
            return self.reference_at(np.linspace(0.0, min(end, self.duration), samples))
        return self.reference_at(np.linspace(0.0, self.duration, samples))

    # --- obstacles -----------------------------------------------------------------------------
    def box_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Static boxes: centres (K, 3) and half extents (K, 3), m."""
        if not self.box_list:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return (np.array([b.center for _, b in self.box_list], dtype=np.float64),
                np.array([b.half_extents for _, b in self.box_list], dtype=np.float64))

    def sphere_radii(self) -> np.ndarray:
        return np.array([s.radius for s in self.sphere_list], dtype=np.float64)

    def sphere_positions(self, t: float) -> np.ndarray:
        """True sphere centres (S, 3) m at t; a sphere that has not appeared yet is NaN."""
        out = np.full((len(self.sphere_list), 3), np.nan)
        for i, s in enumerate(self.sphere_list):
            if t >= s.appear_at:
                out[i] = s.position(t)
        return out

    # --- measurements --------------------------------------------------------------------------
    def measure_joints(self, theta: np.ndarray, t: float) -> np.ndarray:
        """What the controller's joint sensors report (B, n): noisy, or NaN during a dropout."""
        out = np.array(theta, dtype=np.float64, copy=True)
        if self.fault.joint_noise_std > 0:
            out = out + self._rng.normal(0.0, self.fault.joint_noise_std, size=out.shape)
        spike = self.fault.joint_spike
        if spike is not None and abs(t - float(spike["time"])) < 1e-9:
            out[..., int(spike.get("joint", 1)) - 1] += float(spike.get("value", 1.0e3))
        if _in_windows(t, self.fault.joint_dropout):
            out[:] = np.nan
        return out

    def solver_fault(self, t: float) -> bool:
        """Whether the NMPC problem at time t is to be poisoned (fault injection)."""
        return any(abs(t - x) < 1e-9 for x in self.fault.solver_fault_at)

    def measure_objects(self, t: float) -> np.ndarray:
        """Measured positions of the objects the controller forecasts (n_obj, 3): the moving
        spheres, then the target (S3). NaN during an obstacle dropout or before appearance."""
        pos = self.sphere_positions(t)
        if self.target_is_moving_object:
            pos = np.vstack([pos, self.reference_at(t)[None]])
        if _in_windows(t, self.fault.obstacle_dropout):
            pos[:] = np.nan
        return pos

    @property
    def n_objects(self) -> int:
        return len(self.sphere_list) + int(self.target_is_moving_object)
