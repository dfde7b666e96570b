"""Raw URDF reading: the XML tree as links and joints, every number in float64.

This module only reads what the file says (no chain logic): link inertials, visual and collision
geometry, joint origins, axes, limits and mimic tags. The file is parsed from bytes, so an XML
encoding declaration (``<?xml version="1.0" encoding="utf-8"?>``, as in the UR5's URDF) is
honoured. :mod:`nnmpc.robot.description` turns the tree into the serial chain nnmpc uses.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nnmpc.robot.errors import RobotConfigError


def rpy_matrix(rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """(3, 3) rotation of URDF roll-pitch-yaw (fixed axes x, then y, then z), float64."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ], dtype=np.float64)


def homogeneous(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) transform from a URDF origin (xyz in m, rpy in rad), float64."""
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


@dataclass(frozen=True)
class UrdfInertial:
    """mass kg; origin (4, 4) link-from-inertial-frame; inertia (3, 3) kg m² about the COM, in
    the inertial frame."""

    mass: float
    origin: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class UrdfGeometry:
    """One visual or collision element of a link.

    kind: ``box`` | ``cylinder`` | ``sphere`` | ``mesh``; origin (4, 4) link-from-geometry;
    size: box edge lengths (3,), or (radius, length) for a cylinder, (radius,) for a sphere,
    the scale (3,) for a mesh; filename: the mesh URI as written (meshes only).
    """

    kind: str
    origin: np.ndarray
    size: tuple[float, ...]
    filename: str | None = None


@dataclass(frozen=True)
class UrdfLink:
    name: str
    inertial: UrdfInertial | None
    visuals: tuple[UrdfGeometry, ...] = ()
    collisions: tuple[UrdfGeometry, ...] = ()


@dataclass(frozen=True)
class UrdfJoint:
    """A joint as written: type, parent and child link names, origin (4, 4) parent-from-joint,
    unit axis (3,) in the joint frame, limits (None where the file gives none), mimicked joint."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None
    mimic: str | None = None


@dataclass(frozen=True)
class UrdfModel:
    name: str
    links: dict[str, UrdfLink]
    joints: tuple[UrdfJoint, ...]
    path: str = ""

    @property
    def directory(self) -> Path:
        return Path(self.path).parent


def _floats(text: str | None, count: int, where: str, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
    if text is None:
        if default is None:
            raise RobotConfigError(f"robot.urdf: {where}: missing value")
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise RobotConfigError(f"robot.urdf: {where}: not numbers: {text!r}") from exc
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise RobotConfigError(f"robot.urdf: {where}: expected {count} finite numbers, got {text!r}")
    return values


def _attr(el: ET.Element, name: str, where: str) -> float:
    value = el.get(name)
    return _floats(value, 1, f"{where} attribute {name!r}")[0]


def _opt_attr(el: ET.Element | None, name: str, where: str) -> float | None:
    if el is None or el.get(name) is None:
        return None
    return _attr(el, name, where)


def _origin(el: ET.Element | None, where: str) -> np.ndarray:
    if el is None:
        return np.eye(4, dtype=np.float64)
    xyz = _floats(el.get("xyz"), 3, f"{where} origin xyz", (0.0, 0.0, 0.0))
    rpy = _floats(el.get("rpy"), 3, f"{where} origin rpy", (0.0, 0.0, 0.0))
    return homogeneous(xyz, rpy)


def _geometry(el: ET.Element, where: str) -> UrdfGeometry | None:
    geo = el.find("geometry")
    if geo is None or len(geo) == 0:
        return None
    shape = geo[0]
    origin = _origin(el.find("origin"), where)
    if shape.tag == "box":
        return UrdfGeometry("box", origin, _floats(shape.get("size"), 3, f"{where} box size"))
    if shape.tag == "cylinder":
        return UrdfGeometry("cylinder", origin, (_attr(shape, "radius", where), _attr(shape, "length", where)))
    if shape.tag == "sphere":
        return UrdfGeometry("sphere", origin, (_attr(shape, "radius", where),))
    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise RobotConfigError(f"robot.urdf: {where}: mesh without a filename")
        scale = _floats(shape.get("scale"), 3, f"{where} mesh scale", (1.0, 1.0, 1.0))
        return UrdfGeometry("mesh", origin, scale, filename)
    return None  # capsules and other extensions: not part of the URDF standard


def _inertial(el: ET.Element | None, where: str) -> UrdfInertial | None:
    if el is None:
        return None
    mass_el = el.find("mass")
    mass = 0.0 if mass_el is None else _attr(mass_el, "value", f"{where} mass")
    if mass < 0:
        raise RobotConfigError(f"robot.urdf: {where}: mass {mass} must be >= 0")
    i = el.find("inertia")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    ixx, ixy, ixz, iyy, iyz, izz = (0.0,) * 6 if i is None else (
        float(_opt_attr(i, k, f"{where} inertia") or 0.0) for k in names)
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=np.float64)
    return UrdfInertial(mass, _origin(el.find("origin"), where), inertia)


def parse_urdf(data: bytes, path: str = "") -> UrdfModel:
    """Parse URDF bytes (any XML encoding declaration) into a :class:`UrdfModel`.

    Only the ``<link>`` and ``<joint>`` children of ``<robot>`` are read (``<transmission>``
    blocks, which also contain ``<joint>`` tags, are skipped).

    Raises:
        RobotConfigError: not XML, no ``<robot>`` root, duplicate names, malformed numbers,
            joints naming unknown links.
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise RobotConfigError(f"robot.urdf: cannot parse {path or 'the URDF'}: {exc}") from exc
    if root.tag != "robot":
        raise RobotConfigError(f"robot.urdf: {path or 'the file'} has root <{root.tag}>, expected <robot>")
    links: dict[str, UrdfLink] = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise RobotConfigError("robot.urdf: a <link> without a name")
        if name in links:
            raise RobotConfigError(f"robot.urdf: link {name!r} defined twice")
        where = f"link {name!r}"
        visuals = tuple(g for v in el.findall("visual") if (g := _geometry(v, f"{where} visual")) is not None)
        collisions = tuple(g for c in el.findall("collision")
                           if (g := _geometry(c, f"{where} collision")) is not None)
        links[name] = UrdfLink(name, _inertial(el.find("inertial"), where), visuals, collisions)
    joints: list[UrdfJoint] = []
    seen: set[str] = set()
    for el in root.findall("joint"):
        name, jtype = el.get("name"), el.get("type")
        if not name or not jtype:
            raise RobotConfigError("robot.urdf: a <joint> without a name or type")
        if name in seen:
            raise RobotConfigError(f"robot.urdf: joint {name!r} defined twice")
        seen.add(name)
        where = f"joint {name!r}"
        parent_el, child_el = el.find("parent"), el.find("child")
        parent = None if parent_el is None else parent_el.get("link")
        child = None if child_el is None else child_el.get("link")
        for role, link in (("parent", parent), ("child", child)):
            if link not in links:
                raise RobotConfigError(f"robot.urdf: {where}: {role} link {link!r} is not defined")
        axis_el = el.find("axis")
        axis = np.array(_floats(None if axis_el is None else axis_el.get("xyz"), 3, f"{where} axis",
                                (1.0, 0.0, 0.0)), dtype=np.float64)
        if jtype in ("revolute", "continuous", "prismatic"):
            norm = float(np.linalg.norm(axis))
            if not norm > 0:
                raise RobotConfigError(f"robot.urdf: {where}: axis must be non-zero")
            axis = axis / norm
        lim = el.find("limit")
        mimic = el.find("mimic")
        joints.append(UrdfJoint(
            name=name, type=jtype, parent=str(parent), child=str(child), origin=_origin(el.find("origin"), where),
            axis=axis, lower=_opt_attr(lim, "lower", where), upper=_opt_attr(lim, "upper", where),
            velocity=_opt_attr(lim, "velocity", where), effort=_opt_attr(lim, "effort", where),
            mimic=None if mimic is None else mimic.get("joint"),
        ))
    return UrdfModel(root.get("name") or "robot", links, tuple(joints), path)


def read_urdf(path: str | Path) -> UrdfModel:
    """Read and parse a URDF file (bytes, so XML declarations are honoured)."""
    p = Path(path)
    if not p.is_file():
        raise RobotConfigError(f"robot.urdf: file not found: {str(p)!r}")
    return parse_urdf(p.read_bytes(), str(p))
