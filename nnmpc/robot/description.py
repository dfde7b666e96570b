"""Robot description: the serial revolute chain from a URDF's root to its end-effector link.

The URDF is the single source of the arm's geometry and inertia (docs/model.md#frames, #arms). It is read in
float64 (:mod:`nnmpc.robot.urdf_reader`) and reduced to the chain nnmpc works with:

- the joints on the path root → end effector are the chain: ``revolute`` and ``continuous``
  joints are its degrees of freedom, ``fixed`` ones are folded into the next joint origin (or
  the end-effector transform); any other joint type on that path is refused;
- every other link is rigidly attached to the moving link it hangs from: fixed children, and
  branches off the path (Panda's fingers) with their joints held at zero. Their masses, centres
  of mass and inertias are lumped into that moving link exactly (parallel-axis theorem); links
  that hang from the root before the first joint are fixed to the world (``base_links``);
- limits per joint: position from the URDF (asymmetric where it says so; ``continuous`` joints
  get ``continuous_range``), speed and effort (∞ where the file gives none or 0).

Nothing downstream holds a second copy of link lengths: kinematics, dynamics, collision
capsules and meshes are all built from the :class:`SerialChainDescription` returned here.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from nnmpc.robot.assets import PACKAGED_URDFS, packaged_urdf, urdf_path
from nnmpc.robot.errors import RobotConfigError
from nnmpc.robot.meshes import LinkMesh, link_meshes
from nnmpc.robot.urdf_reader import UrdfJoint, UrdfModel, read_urdf

__all__ = [
    "CollisionShape",
    "LinkPlacement",
    "PACKAGED_URDFS",
    "RobotConfigError",
    "SerialChainDescription",
    "load_description",
    "packaged_urdf",
]

log = logging.getLogger(__name__)

DOF_TYPES = ("revolute", "continuous")


@dataclass(frozen=True)
class LinkPlacement:
    """Where a URDF link sits: rigidly in moving link ``link`` (0-based; −1: fixed to the
    world) with ``transform`` (4, 4) float64 = that link's frame (the world's for −1) from the
    URDF link's frame."""

    link: int
    transform: np.ndarray


@dataclass(frozen=True)
class CollisionShape:
    """One URDF collision element, placed in its moving link.

    link: 0-based moving link (−1: fixed to the world); urdf_link: the URDF link it was written
    in; kind: ``box`` | ``cylinder`` | ``sphere`` | ``mesh``; transform (4, 4): the moving link's
    frame (world for −1) from the geometry's frame; size: as in :class:`~nnmpc.robot.urdf_reader.UrdfGeometry`;
    filename: the mesh URI for meshes.
    """

    link: int
    urdf_link: str
    kind: str
    transform: np.ndarray
    size: tuple[float, ...]
    filename: str | None = None


@dataclass(frozen=True, eq=False)
class SerialChainDescription:
    """A serial chain of ``n`` revolute joints, each moving one link, in float64.

    Attributes (n = number of revolute joints):
        name: robot name from the URDF.
        joint_names: the n revolute joint names, root to tip.
        link_names: the n moving link names (child of each joint).
        base: (4, 4) world-from-first-joint transform at zero angle (fixed joints folded in);
            the world frame is the URDF's root link.
        joint_origins: (n, 4, 4) parent-link-from-joint-frame transforms at zero angle;
            entry 0 is the identity (relative to ``base``).
        axes: (n, 3) unit joint axes in each joint's own frame.
        tool: (4, 4) last-link-from-end-effector transform.
        masses: (n,) link masses in kg (lumped).
        coms: (n, 3) centre of mass of each link in its own frame, m.
        inertias: (n, 3, 3) inertia tensor about the centre of mass, in the link frame, kg m².
        lower, upper: (n,) joint position limits, rad.
        velocity_limits, effort_limits: (n,) rad/s and N m (∞ where the URDF gives none).
        urdf_path: the file it came from.
        ee_link: the end-effector link; root_link: the URDF's root (the world frame).
        joint_types: ``revolute`` | ``continuous`` per joint.
        locked_joints: movable URDF joints off the chain, held at zero and lumped.
        lumped_links: per moving link, the URDF links merged into it (itself first).
        base_links: URDF links fixed to the world (before the first joint).
        placements: every URDF link's :class:`LinkPlacement`.
        urdf: the parsed file (for meshes and collision geometry).
    """

    name: str
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    base: torch.Tensor
    joint_origins: torch.Tensor
    axes: torch.Tensor
    tool: torch.Tensor
    masses: torch.Tensor
    coms: torch.Tensor
    inertias: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    velocity_limits: torch.Tensor
    effort_limits: torch.Tensor
    urdf_path: str
    ee_link: str = ""
    root_link: str = ""
    joint_types: tuple[str, ...] = ()
    locked_joints: tuple[str, ...] = ()
    lumped_links: tuple[tuple[str, ...], ...] = ()
    base_links: tuple[str, ...] = ()
    placements: dict[str, LinkPlacement] = field(default_factory=dict)
    urdf: UrdfModel | None = None

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def link_index(self, link: int | str) -> int:
        """Index 0..n-1 of a moving link given as its name or as a 1-based number (paper style)."""
        if isinstance(link, str):
            if link not in self.link_names:
                raise RobotConfigError(f"link: unknown link {link!r}; known: {list(self.link_names)}")
            return self.link_names.index(link)
        if not 1 <= int(link) <= self.n_joints:
            raise RobotConfigError(f"link: link number {link} outside 1..{self.n_joints}")
        return int(link) - 1

    def joint_index(self, joint: int | str) -> int:
        """Index 0..n-1 of a joint given as its name or as a 1-based number."""
        if isinstance(joint, str):
            if joint not in self.joint_names:
                raise RobotConfigError(f"joint: unknown joint {joint!r}; known: {list(self.joint_names)}")
            return self.joint_names.index(joint)
        if not 1 <= int(joint) <= self.n_joints:
            raise RobotConfigError(f"joint: joint number {joint} outside 1..{self.n_joints}")
        return int(joint) - 1

    @cached_property
    def collision_shapes(self) -> tuple[CollisionShape, ...]:
        """Every URDF collision element, placed in the moving link it is attached to (or the world)."""
        if self.urdf is None:
            return ()
        out = []
        for name, place in self.placements.items():
            for g in self.urdf.links[name].collisions:
                out.append(CollisionShape(place.link, name, g.kind, place.transform @ g.origin, g.size, g.filename))
        return tuple(out)

    @cached_property
    def meshes(self) -> tuple[LinkMesh, ...]:
        """Per link, the mesh files to draw it with: tuple of :class:`~nnmpc.robot.meshes.LinkMesh`
        (see :func:`nnmpc.robot.meshes.link_meshes` for the choice of files)."""
        if self.urdf is None:
            return ()
        return link_meshes(self.urdf, Path(self.urdf_path).parent, self.placements, self.name)

    def with_limits(self, lower: Sequence[float] | None = None, upper: Sequence[float] | None = None,
                    velocity: Sequence[float] | None = None,
                    effort: Sequence[float] | None = None) -> SerialChainDescription:
        """A copy with some per-joint limits replaced ((n,) each; None keeps the URDF's)."""
        def tensor(values: Sequence[float] | None, current: torch.Tensor) -> torch.Tensor:
            return current if values is None else torch.tensor(list(values), dtype=torch.float64)

        lo, hi = tensor(lower, self.lower), tensor(upper, self.upper)
        bad = [n for n, a, b in zip(self.joint_names, lo.tolist(), hi.tolist(), strict=True) if not a < b]
        if bad:
            raise RobotConfigError(f"robot.limits: lower must be < upper for joint(s) {bad}")
        return dataclasses.replace(self, lower=lo, upper=hi, velocity_limits=tensor(velocity, self.velocity_limits),
                                   effort_limits=tensor(effort, self.effort_limits))


def _tree(model: UrdfModel) -> tuple[str, dict[str, list[UrdfJoint]], dict[str, UrdfJoint]]:
    """Root link name, child joints per link, parent joint per link; refuses non-trees."""
    parent_joint: dict[str, UrdfJoint] = {}
    children: dict[str, list[UrdfJoint]] = {name: [] for name in model.links}
    for j in model.joints:
        if j.child in parent_joint:
            raise RobotConfigError(f"robot.urdf: link {j.child!r} has two parent joints "
                                   f"({parent_joint[j.child].name!r}, {j.name!r}): not a serial chain")
        parent_joint[j.child] = j
        children[j.parent].append(j)
    roots = [name for name in model.links if name not in parent_joint]
    if len(roots) != 1:
        raise RobotConfigError(f"robot.urdf: expected one root link, found {roots}: not a serial chain")
    reached, stack = {roots[0]}, [roots[0]]
    while stack:
        for j in children[stack.pop()]:
            reached.add(j.child)
            stack.append(j.child)
    if len(reached) != len(model.links):
        raise RobotConfigError(f"robot.urdf: links {sorted(set(model.links) - reached)} are not connected "
                               "to the root (a kinematic loop?)")
    return roots[0], children, parent_joint


def _combine(bodies: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """Lump rigid bodies (mass kg, COM (3,), inertia about the COM (3, 3), one frame) into one:
    total mass, common COM and the inertia about it (parallel-axis theorem)."""
    if len(bodies) == 1:
        return bodies[0]
    mass = float(sum(m for m, _, _ in bodies))
    if mass <= 0:
        return 0.0, np.zeros(3), np.sum([I for _, _, I in bodies], axis=0)
    com = np.sum([m * c for m, c, _ in bodies], axis=0) / mass
    inertia = np.zeros((3, 3))
    for m, c, I in bodies:
        d = c - com
        inertia = inertia + I + m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


def _chain(model: UrdfModel, ee_link: str | None) -> tuple[str, dict[str, list[UrdfJoint]], str, list[UrdfJoint]]:
    """(root, children, the end-effector link, the joints from the root to it)."""
    root, children, parent_joint = _tree(model)
    leaves = [name for name in model.links if not children[name]]
    if ee_link is None:
        if len(leaves) != 1:
            raise RobotConfigError(f"robot.ee_link: the URDF has several leaf links {leaves}; name one")
        ee_link = leaves[0]
    if ee_link not in model.links:
        raise RobotConfigError(f"robot.ee_link: unknown link {ee_link!r}; known: {sorted(model.links)}")
    chain: list[UrdfJoint] = []
    node = ee_link
    while node in parent_joint:
        chain.append(parent_joint[node])
        node = parent_joint[node].parent
    chain.reverse()
    for j in chain:
        if j.type not in (*DOF_TYPES, "fixed"):
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} on the path to {ee_link!r} has type {j.type!r}; "
                                   "only revolute, continuous and fixed joints are supported there")
        if j.mimic is not None and j.type != "fixed":
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} on the path to {ee_link!r} mimics {j.mimic!r}; "
                                   "mimic joints are not supported on the chain")
    return root, children, ee_link, chain


def _placements(root: str, children: dict[str, list[UrdfJoint]], dof_index: dict[str, int]
                ) -> tuple[dict[str, LinkPlacement], list[str]]:
    """Every link's moving link and fixed transform (joints off the chain held at zero), and
    the names of those held joints."""
    placements: dict[str, LinkPlacement] = {root: LinkPlacement(-1, np.eye(4))}
    locked: list[str] = []
    stack = [root]
    while stack:
        name = stack.pop()
        place = placements[name]
        for j in children[name]:
            if j.name in dof_index:
                placements[j.child] = LinkPlacement(dof_index[j.name], np.eye(4))
            else:
                if j.type != "fixed":
                    locked.append(j.name)
                placements[j.child] = LinkPlacement(place.link, place.transform @ j.origin)
            stack.append(j.child)
    return placements, locked


def _joint_frames(dofs: list[UrdfJoint], placements: dict[str, LinkPlacement]
                  ) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
    """(base (4, 4), each joint's origin in its parent's frame, the moving links' names)."""
    origins, link_names = [], []
    base = np.eye(4)
    for k, j in enumerate(dofs):
        parent = placements[j.parent]
        if parent.link != k - 1:  # cannot happen in a tree; guards the construction above
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} does not follow joint {k - 1} on the chain")
        T = parent.transform @ j.origin
        if k == 0:
            base, T = T, np.eye(4)
        origins.append(T)
        link_names.append(j.child)
    return base, origins, link_names


def _lumped_links(model: UrdfModel, placements: dict[str, LinkPlacement], link_names: list[str]
                  ) -> tuple[list[tuple[float, np.ndarray, np.ndarray]], list[list[str]]]:
    """Each moving link's lumped (mass, COM, inertia) with the fixed links it carries, and the
    names of those links (its own first)."""
    n = len(link_names)
    bodies: list[list[tuple[float, np.ndarray, np.ndarray]]] = [[] for _ in range(n)]
    members: list[list[str]] = [[] for _ in range(n)]
    for name, place in placements.items():
        if place.link < 0:
            continue
        members[place.link].append(name)
        inert = model.links[name].inertial
        if inert is None:
            continue
        frame = place.transform @ inert.origin
        R = frame[:3, :3]
        bodies[place.link].append((inert.mass, frame[:3, 3].copy(), R @ inert.inertia @ R.T))
    lumped = [_combine(b) if b else (0.0, np.zeros(3), np.zeros((3, 3))) for b in bodies]
    return lumped, [[link_names[i]] + sorted(m for m in members[i] if m != link_names[i]) for i in range(n)]


def _limits(dofs: list[UrdfJoint], continuous_range: tuple[float, float]) -> tuple[list[float], ...]:
    """(lower, upper, velocity, effort) per joint (inf where the URDF gives none)."""
    lo, hi, vel, eff = [], [], [], []
    for j in dofs:
        if j.type == "continuous":
            a, b = (float(v) for v in continuous_range)
        else:
            a = -math.pi if j.lower is None else j.lower
            b = math.pi if j.upper is None else j.upper
        if not a < b:
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} has lower limit {a} >= upper limit {b}")
        lo.append(a)
        hi.append(b)
        vel.append(j.velocity if j.velocity else math.inf)
        eff.append(j.effort if j.effort else math.inf)
    return lo, hi, vel, eff


def load_description(urdf: str | Path = "paper4dof", ee_link: str | None = None, *,
                     continuous_range: tuple[float, float] = (-math.pi, math.pi)) -> SerialChainDescription:
    """Parse a URDF into a :class:`SerialChainDescription`.

    Args:
        urdf: a packaged robot name (``paper4dof``, ``panda``, ``ur5``) or a path to a ``.urdf``.
        ee_link: the end-effector link; default: the tree's single leaf link.
        continuous_range: (lower, upper) rad given to ``continuous`` joints.

    Raises:
        RobotConfigError: missing file, unparsable XML, a link with two parents or several roots,
            an unknown end-effector link, a joint type other than revolute, continuous or fixed
            on the path to the end effector (e.g. prismatic), no revolute joint on it.
    """
    path = urdf_path(urdf)
    model = read_urdf(path)
    root, children, ee_link, chain = _chain(model, ee_link)
    dofs = [j for j in chain if j.type in DOF_TYPES]
    if not dofs:
        raise RobotConfigError(f"robot.urdf: no revolute joint between the root {root!r} and {ee_link!r}")
    placements, locked = _placements(root, children, {j.name: k for k, j in enumerate(dofs)})
    if locked:
        log.info("robot %s: joints off the chain held at zero and lumped: %s", model.name, locked)
    base, origins, link_names = _joint_frames(dofs, placements)
    tool = placements[ee_link].transform
    lumped, members = _lumped_links(model, placements, link_names)
    lo, hi, vel, eff = _limits(dofs, continuous_range)

    def t(x) -> torch.Tensor:
        return torch.tensor(np.asarray(x), dtype=torch.float64)

    return SerialChainDescription(
        name=model.name,
        joint_names=tuple(j.name for j in dofs),
        link_names=tuple(link_names),
        base=t(base),
        joint_origins=t(np.stack(origins)),
        axes=t(np.stack([j.axis for j in dofs])),
        tool=t(tool),
        masses=t([m for m, _, _ in lumped]),
        coms=t(np.stack([c for _, c, _ in lumped])),
        inertias=t(np.stack([I for _, _, I in lumped])),
        lower=t(lo),
        upper=t(hi),
        velocity_limits=t(vel),
        effort_limits=t(eff),
        urdf_path=str(path),
        ee_link=ee_link,
        root_link=root,
        joint_types=tuple(j.type for j in dofs),
        locked_joints=tuple(locked),
        lumped_links=tuple(tuple(m) for m in members),
        base_links=tuple(name for name, p in placements.items() if p.link < 0),
        placements=placements,
        urdf=model,
    )
