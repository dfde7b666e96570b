"""Where robot files live: packaged robot names and ``package://`` URIs.

Robots are addressed by a short name or by a path. ``paper4dof`` ships inside nnmpc; ``panda``
and ``ur5`` come from the ``example-robot-data`` package, whose wheel installs its URDFs and
meshes under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots/``. That directory
is found through the installed distribution's metadata (no hard-coded site-packages path).
"""

from __future__ import annotations

import os
from functools import cache
from importlib import metadata, resources
from pathlib import Path

from nnmpc.robot.errors import RobotConfigError

ERD = "example-robot-data"
# name -> (where, path inside it)
PACKAGED_URDFS: dict[str, tuple[str, str]] = {
    "paper4dof": ("nnmpc", "urdf/paper4dof.urdf"),
    "panda": (ERD, "robots/panda_description/urdf/panda_collision.urdf"),
    "ur5": (ERD, "robots/ur_description/urdf/ur5_robot.urdf"),
}


@cache
def cmeel_share_dir() -> Path | None:
    """``<site-packages>/cmeel.prefix/share`` of the installed example-robot-data wheel, or None."""
    try:
        dist = metadata.distribution(ERD)
    except metadata.PackageNotFoundError:
        return None
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    return share if share.is_dir() else None


def example_robot_data_dir() -> Path:
    """The example-robot-data share directory (it holds ``robots/``).

    Raises:
        RobotConfigError: the package is not installed.
    """
    share = cmeel_share_dir()
    if share is None or not (share / ERD).is_dir():
        raise RobotConfigError(f"robot.urdf: the {ERD!r} package is not installed (pip install {ERD})")
    return share / ERD


def packaged_urdf(name: str) -> Path:
    """Path of a packaged robot's URDF: ``paper4dof`` (in nnmpc), ``panda``, ``ur5`` (example-robot-data)."""
    if name not in PACKAGED_URDFS:
        raise RobotConfigError(f"robot.urdf: unknown packaged robot {name!r}; known: {sorted(PACKAGED_URDFS)}")
    where, rel = PACKAGED_URDFS[name]
    if where == "nnmpc":
        return Path(str(resources.files("nnmpc.robot") / rel))
    return example_robot_data_dir() / rel


def urdf_path(urdf: str | Path) -> Path:
    """A packaged robot name or a file path → the URDF file's path (existence checked)."""
    path = packaged_urdf(str(urdf)) if str(urdf) in PACKAGED_URDFS else Path(urdf).expanduser()
    if not path.is_file():
        raise RobotConfigError(f"robot.urdf: file not found: {str(path)!r}")
    return path


def _package_roots(package: str, urdf_dir: Path) -> list[Path]:
    """Directories that may be ``package://<package>``: an ancestor of the URDF with that name,
    ``share/<package>`` of the cmeel prefix, ROS_PACKAGE_PATH and AMENT_PREFIX_PATH entries."""
    roots = [a for a in (urdf_dir, *urdf_dir.parents) if a.name == package]
    share = cmeel_share_dir()
    if share is not None:
        roots.append(share / package)
    for entry in filter(None, os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
        p = Path(entry)
        roots.append(p if p.name == package else p / package)
    for entry in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        roots.append(Path(entry) / "share" / package)
    return roots


def resolve_uri(uri: str, urdf_dir: str | Path) -> Path | None:
    """File of a URDF mesh URI: ``package://pkg/rest``, ``file:///abs`` or a path relative to the
    URDF's directory. Returns None when no candidate exists."""
    base = Path(urdf_dir)
    if uri.startswith("package://"):
        package, _, rest = uri[len("package://"):].partition("/")
        for root in _package_roots(package, base):
            candidate = root / rest
            if candidate.is_file():
                return candidate
        return None
    if uri.startswith("file://"):
        candidate = Path(uri[len("file://"):])
    else:
        candidate = Path(uri) if Path(uri).is_absolute() else base / uri
    return candidate if candidate.is_file() else None
