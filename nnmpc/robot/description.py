"""Robot description: a serial revolute chain read from a URDF.

The URDF is the single source of the arm's geometry and inertia (SPEC §2). It is parsed
with pytorch-kinematics (structure, joint axes, limits) and with the URDF parser that
pytorch-kinematics bundles (inertials, which pytorch-kinematics' chain does not keep).
Nothing downstream holds a second copy of link lengths: kinematics, dynamics and the link
capsules are all built from the :class:`SerialChainDescription` returned here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import torch

_PACKAGED = {"paper4dof": "paper4dof.urdf"}


class RobotConfigError(ValueError):
    """A robot description or robot config value is invalid; the message names the key."""


def packaged_urdf(name: str) -> Path:
    """Path of a URDF shipped inside the package (``paper4dof``)."""
    if name not in _PACKAGED:
        raise RobotConfigError(f"robot.urdf: unknown packaged robot {name!r}; known: {sorted(_PACKAGED)}")
    return Path(str(resources.files("nnmpc.robot") / "urdf" / _PACKAGED[name]))


def _rpy_matrix(rpy: tuple[float, float, float]) -> list[list[float]]:
    """Rotation matrix of URDF roll-pitch-yaw (fixed axes x, y, z), in float64 Python floats."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


def _homogeneous(xyz, rpy) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor(_rpy_matrix(tuple(rpy)), dtype=torch.float64)
    T[:3, 3] = torch.tensor(list(xyz), dtype=torch.float64)
    return T


@dataclass(frozen=True)
class SerialChainDescription:
    """A serial chain of ``n`` revolute joints, each moving one link, in float64.

    Attributes (n = number of revolute joints):
        name: robot name from the URDF.
        joint_names: the n revolute joint names, root to tip.
        link_names: the n moving link names (child of each joint).
        base: (4, 4) world-from-first-joint-parent transform (fixed joints folded in).
        joint_origins: (n, 4, 4) parent-link-from-joint-frame transforms at zero angle;
            entry 0 is relative to ``base``.
        axes: (n, 3) unit joint axes in each joint's own frame.
        tool: (4, 4) last-link-from-end-effector transform.
        masses: (n,) link masses in kg.
        coms: (n, 3) centre of mass of each link in its own frame, m.
        inertias: (n, 3, 3) inertia tensor about the centre of mass, in the link frame, kg m².
        lower, upper: (n,) joint position limits, rad.
        velocity_limits, effort_limits: (n,) from the URDF (rad/s, N m).
        urdf_path: the file it came from.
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


def load_description(urdf: str | Path = "paper4dof", ee_link: str | None = None) -> SerialChainDescription:
    """Parse a URDF into a :class:`SerialChainDescription`.

    Args:
        urdf: a packaged robot name (``"paper4dof"``) or a path to a ``.urdf`` file.
        ee_link: the end-effector link; default: the chain's single leaf link.

    Raises:
        RobotConfigError: missing file, a non-serial chain, prismatic joints, negative masses.
    """
    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    path = packaged_urdf(str(urdf)) if str(urdf) in _PACKAGED else Path(urdf)
    if not path.is_file():
        raise RobotConfigError(f"robot.urdf: file not found: {str(path)!r}")
    text = path.read_text()
    try:
        model = URDF.from_xml_string(text)
        chain = pk.build_chain_from_urdf(text.encode())
    except Exception as exc:  # parser errors come in many types
        raise RobotConfigError(f"robot.urdf: cannot parse {str(path)!r}: {exc}") from exc

    links = {link.name: link for link in model.links}
    children: dict[str, list] = {}
    for j in model.joints:
        children.setdefault(j.parent, []).append(j)
    leaves = [name for name in links if name not in children]
    if ee_link is None:
        if len(leaves) != 1:
            raise RobotConfigError(f"robot.ee_link: chain has leaves {leaves}; name one")
        ee_link = leaves[0]
    if ee_link not in links:
        raise RobotConfigError(f"robot.ee_link: unknown link {ee_link!r}")
    parent_joint = {j.child: j for j in model.joints}
    path_joints = []
    node = ee_link
    while node in parent_joint:
        j = parent_joint[node]
        path_joints.append(j)
        node = j.parent
    path_joints.reverse()

    pk_joint_names = set(chain.get_joint_parameter_names())
    T_acc = torch.eye(4, dtype=torch.float64)
    base = None
    origins, axes, names, link_names = [], [], [], []
    masses, coms, inertias, lo, hi, vel, eff = [], [], [], [], [], [], []
    for j in path_joints:
        xyz = j.origin.xyz if j.origin is not None else (0.0, 0.0, 0.0)
        rpy = j.origin.rpy if j.origin is not None else (0.0, 0.0, 0.0)
        T = T_acc @ _homogeneous(xyz, rpy)
        if j.type == "fixed":
            T_acc = T
            continue
        if j.type not in ("revolute", "continuous"):
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} has type {j.type!r}; only revolute chains")
        if j.name not in pk_joint_names:
            raise RobotConfigError(f"robot.urdf: joint {j.name!r} not in the parsed chain")
        if base is None:
            base, T = T, torch.eye(4, dtype=torch.float64)
        origins.append(T)
        T_acc = torch.eye(4, dtype=torch.float64)
        axis = torch.tensor(list(j.axis) if j.axis is not None else [1.0, 0.0, 0.0], dtype=torch.float64)
        axes.append(axis / axis.norm())
        names.append(j.name)
        link_names.append(j.child)
        link = links[j.child]
        inert = link.inertial
        if inert is None:
            masses.append(0.0)
            coms.append(torch.zeros(3, dtype=torch.float64))
            inertias.append(torch.zeros(3, 3, dtype=torch.float64))
        else:
            if inert.mass is None or inert.mass < 0:
                raise RobotConfigError(f"robot.urdf: link {j.child!r} mass {inert.mass} must be >= 0")
            o = inert.origin
            R = torch.tensor(_rpy_matrix(tuple(o.rpy)) if o is not None else _rpy_matrix((0, 0, 0)),
                             dtype=torch.float64)
            c = torch.tensor(list(o.xyz) if o is not None else [0.0, 0.0, 0.0], dtype=torch.float64)
            i = inert.inertia
            I = torch.tensor([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]],
                             dtype=torch.float64)
            masses.append(float(inert.mass))
            coms.append(c)
            inertias.append(R @ I @ R.T)
        lim = j.limit
        lo.append(float(lim.lower) if lim is not None and lim.lower is not None else -math.pi)
        hi.append(float(lim.upper) if lim is not None and lim.upper is not None else math.pi)
        vel.append(float(lim.velocity) if lim is not None and lim.velocity else math.inf)
        eff.append(float(lim.effort) if lim is not None and lim.effort else math.inf)
    if base is None:
        raise RobotConfigError(f"robot.urdf: no revolute joint between the root and {ee_link!r}")
    f64 = torch.float64
    return SerialChainDescription(
        name=model.name,
        joint_names=tuple(names),
        link_names=tuple(link_names),
        base=base,
        joint_origins=torch.stack(origins),
        axes=torch.stack(axes),
        tool=T_acc,
        masses=torch.tensor(masses, dtype=f64),
        coms=torch.stack(coms),
        inertias=torch.stack(inertias),
        lower=torch.tensor(lo, dtype=f64),
        upper=torch.tensor(hi, dtype=f64),
        velocity_limits=torch.tensor(vel, dtype=f64),
        effort_limits=torch.tensor(eff, dtype=f64),
        urdf_path=str(path),
    )
