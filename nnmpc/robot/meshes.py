"""Mesh files of each link, resolved from the URDF's ``package://`` URIs, for drawing the arm.

The choice per URDF link, in order: its visual meshes when they are in a format Rerun's
``Asset3D`` reads (STL, OBJ, glTF/GLB); else its collision meshes in such a format (the UR5:
DAE visuals, STL collisions); else, for a DAE visual, an STL of the same name beside it or in
a sibling ``collision/`` folder (Panda's ``panda_collision.urdf``: DAE visuals, primitive
collision shapes, STL meshes in ``meshes/collision/``), placed with the visual's origin.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from nnmpc.robot.assets import resolve_uri
from nnmpc.robot.urdf_reader import UrdfModel

log = logging.getLogger(__name__)

READABLE = (".stl", ".obj", ".glb", ".gltf")


class Placement(Protocol):
    """Where a URDF link sits: ``link``, the 0-based moving link it moves with (−1: the world), and
    ``transform`` (4, 4), that link's frame from the URDF link's (a description's ``LinkPlacement``)."""

    @property
    def link(self) -> int: ...

    @property
    def transform(self) -> np.ndarray: ...


@dataclass(frozen=True)
class LinkMesh:
    """A mesh file to draw part of a link with.

    link: 0-based moving link it moves with (−1: fixed to the world); urdf_link: the URDF link;
    path: the file; transform (4, 4) float64: the moving link's frame (the world's for −1) from
    the mesh's frame; scale (3,): per-axis scale of the mesh vertices; source: ``visual``,
    ``collision`` or ``substitute`` (an STL standing in for a DAE visual).
    """

    link: int
    urdf_link: str
    path: Path
    transform: np.ndarray
    scale: tuple[float, float, float]
    source: str


def _substitute(path: Path) -> Path | None:
    """An STL standing in for a mesh Rerun cannot read: same name beside it, or in ../collision/."""
    for candidate in (path.with_suffix(".stl"), path.parent.parent / "collision" / (path.stem + ".stl")):
        if candidate.is_file():
            return candidate
    return None


def link_meshes(model: UrdfModel, directory: Path, placements: Mapping[str, Placement],
                robot: str) -> tuple[LinkMesh, ...]:
    """Every URDF link's mesh files (see the module docstring for the choice), placed in the
    moving link each belongs to: ``model`` the parsed URDF, ``directory`` the folder relative URIs
    start from, ``placements`` each URDF link's place, ``robot`` the name warnings give.
    Unresolvable URIs are skipped with a warning."""
    out: list[LinkMesh] = []
    for name, place in placements.items():
        link = model.links[name]

        def resolved(geoms, name=name):
            for g in geoms:
                if g.kind != "mesh" or g.filename is None:
                    continue
                p = resolve_uri(g.filename, directory)
                if p is None:
                    log.warning("robot %s: link %s: mesh %s not found", robot, name, g.filename)
                    continue
                yield g, p

        visuals = list(resolved(link.visuals))
        chosen = [(g, p, "visual") for g, p in visuals if p.suffix.lower() in READABLE]
        if not chosen:
            chosen = [(g, p, "collision") for g, p in resolved(link.collisions) if p.suffix.lower() in READABLE]
        if not chosen:
            chosen = [(g, s, "substitute") for g, p in visuals if (s := _substitute(p)) is not None]
        for g, p, source in chosen:
            scale = (float(g.size[0]), float(g.size[1]), float(g.size[2]))
            out.append(LinkMesh(place.link, name, p, place.transform @ g.origin, scale, source))
    return tuple(out)


def read_stl(path: str | Path) -> np.ndarray:
    """Vertices of an STL file (binary or ASCII) as (3·F, 3) float64, F triangles, in file units."""
    data = Path(path).read_bytes()
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * count == len(data):
            rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tri = np.frombuffer(data, dtype=rec, count=count, offset=84)
            return tri["v"].reshape(-1, 3).astype(np.float64)
    text = data.decode("ascii", errors="replace").split()
    idx = [i for i, w in enumerate(text) if w == "vertex"]
    return np.array([[float(text[i + 1]), float(text[i + 2]), float(text[i + 3])] for i in idx], dtype=np.float64)


def sample_surface(mesh: LinkMesh, count: int = 20000, seed: int = 0) -> np.ndarray:
    """Points on a mesh's surface (its vertices plus ``count`` area-uniform random points on its
    triangles), (V + count, 3) in its moving link's frame, m (STL only). Vertices alone miss the
    middle of long triangles (a link's tube is a few triangles from end to end)."""
    v = mesh_vertices(mesh)
    tri = v[: len(v) // 3 * 3].reshape(-1, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tri), size=count, p=area / area.sum())
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = tri[pick]
    return np.concatenate([v, t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])])


def mesh_vertices(mesh: LinkMesh) -> np.ndarray:
    """A mesh's vertices (V, 3) in its moving link's frame (the world's for link −1), m (STL only)."""
    if mesh.path.suffix.lower() != ".stl":
        raise ValueError(f"mesh_vertices: only STL files are read, got {mesh.path}")
    v = read_stl(mesh.path) * np.asarray(mesh.scale)
    return v @ mesh.transform[:3, :3].T + mesh.transform[:3, 3]
