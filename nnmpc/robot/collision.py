"""Collision capsules: several per link, each a segment in its link's frame and a radius (docs/model.md#capsules).

Where they come from, per moving link, first match wins:

1. declared in the robot config (``robot.capsules: {urdf_link: [{from, to, radius} | {center,
   radius}, ...]}``, points in that URDF link's frame): robots whose collision shapes are meshes
   (the UR5);
2. the URDF's primitive collision shapes of the link and of everything lumped into it: a
   cylinder of radius r and length l is a capsule of radius r on its axis (it contains the
   cylinder), a sphere a zero-length capsule, a box a capsule on its longest axis with the half
   diagonal of the other two edges as radius (it contains the box); meshes are skipped;
3. one capsule from the link's joint origin to the next joint origin (the last link to the end
   effector) with radius ``link_radius``: the paper's arm (docs/model.md#frames).

Capsules contained in another capsule of the same link (to 0.1 mm) are dropped: the union,
hence every distance, is unchanged (Panda's cylinders carry a sphere at each end that their
capsule already contains; some of its cylinders are rotated by 1.57 rad rather than π/2, so
their ends miss the spheres' centres by up to 0.06 mm). Geometry fixed to the world (before the
first joint) gets no capsule: the controller cannot move it away from anything. Self-collision
is not modelled.

:func:`mesh_coverage` and :func:`adjacent_link_gaps` are the plausibility checks: the capsules
of a link should contain (almost) all vertices of its collision or display meshes, and the
capsules of consecutive links should touch at their joint.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nnmpc.robot.description import CollisionShape, SerialChainDescription
from nnmpc.robot.errors import RobotConfigError
from nnmpc.robot.meshes import sample_surface


@dataclass(frozen=True)
class CapsuleSet:
    """C capsules. links (C,) 0-based moving link of each; points (C, 2, 3) segment end points
    in that link's frame, m; radii (C,) m; names (C,) where each came from."""

    links: tuple[int, ...]
    points: np.ndarray
    radii: np.ndarray
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.links)

    @staticmethod
    def of(items: Sequence[tuple[int, np.ndarray, np.ndarray, float, str]]) -> CapsuleSet:
        """From (link, start (3,), end (3,), radius, name) tuples."""
        if not items:
            return CapsuleSet((), np.zeros((0, 2, 3)), np.zeros(0), ())
        return CapsuleSet(tuple(int(i[0]) for i in items),
                          np.stack([np.stack([np.asarray(i[1], float), np.asarray(i[2], float)]) for i in items]),
                          np.array([float(i[3]) for i in items]), tuple(i[4] for i in items))


def chain_capsules(description: SerialChainDescription, radius: float) -> CapsuleSet:
    """One capsule per link from its joint origin to the next joint origin (the last link's to
    the end effector), in link frames, radius ``radius`` m (the paper's arm, docs/model.md#frames)."""
    if not (math.isfinite(float(radius)) and radius >= 0):
        raise RobotConfigError(f"robot.link_radius: must be >= 0, got {radius}")
    ends = [description.joint_origins[j + 1, :3, 3].numpy() for j in range(description.n_joints - 1)]
    ends.append(description.tool[:3, 3].numpy())
    return CapsuleSet.of([(j, np.zeros(3), e, float(radius), f"{description.link_names[j]}/chain")
                          for j, e in enumerate(ends)])


def shape_capsule(shape: CollisionShape) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The capsule (start, end, radius) that contains a URDF primitive, in its link's frame;
    None for meshes."""
    T = shape.transform
    c = T[:3, 3]
    if shape.kind == "sphere":
        return c.copy(), c.copy(), float(shape.size[0])
    if shape.kind == "cylinder":
        r, length = shape.size
        half = 0.5 * length * T[:3, 2]
        return c - half, c + half, float(r)
    if shape.kind == "box":
        size = np.asarray(shape.size, float)
        k = int(np.argmax(size))
        others = np.delete(size, k)
        half = 0.5 * size[k] * T[:3, k]
        return c - half, c + half, float(0.5 * np.linalg.norm(others))
    return None


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.linalg.norm(p - (a + t * ab)))


def drop_contained(capsules: CapsuleSet, tol: float = 1e-4) -> CapsuleSet:
    """Remove capsules that lie inside another capsule of the same link, to ``tol`` m. A capsule
    is the convex hull of its two end balls, so it lies inside a (convex) capsule iff both end
    balls do."""
    keep = []
    for i in range(len(capsules)):
        a0, a1 = capsules.points[i]
        ra = capsules.radii[i]
        inside = False
        for j in range(len(capsules)):
            if j == i or capsules.links[j] != capsules.links[i]:
                continue
            b0, b1 = capsules.points[j]
            rb = capsules.radii[j]
            if all(_point_segment_distance(p, b0, b1) + ra <= rb + tol for p in (a0, a1)):
                same = np.allclose(capsules.points[j], capsules.points[i], atol=tol) and abs(ra - rb) <= tol
                if not same or j < i:  # of two identical capsules keep the first
                    inside = True
                    break
        if not inside:
            keep.append(i)
    return CapsuleSet(tuple(capsules.links[i] for i in keep), capsules.points[keep], capsules.radii[keep],
                      tuple(capsules.names[i] for i in keep))


def urdf_capsules(description: SerialChainDescription) -> CapsuleSet:
    """Capsules of the URDF's primitive collision shapes on the moving links (none for meshes)."""
    items = []
    count: dict[str, int] = {}
    for s in description.collision_shapes:
        if s.link < 0:
            continue
        cap = shape_capsule(s)
        if cap is None:
            continue
        k = count.get(s.urdf_link, 0)
        count[s.urdf_link] = k + 1
        items.append((s.link, cap[0], cap[1], cap[2], f"{s.urdf_link}/{s.kind}{k}"))
    return CapsuleSet.of(items)


def _vector(value: Any, key: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in value], dtype=float)
    except (TypeError, ValueError) as exc:
        raise RobotConfigError(f"{key}: expected 3 numbers (m), got {value!r}") from exc
    if v.shape != (3,) or not np.isfinite(v).all():
        raise RobotConfigError(f"{key}: expected 3 finite numbers (m), got {value!r}")
    return v


def declared_capsules(description: SerialChainDescription, spec: Mapping[str, Any],
                      key: str = "robot.capsules") -> CapsuleSet:
    """Capsules declared per URDF link: ``{link: [{from: [x, y, z], to: [x, y, z], radius: r}
    | {center: [x, y, z], radius: r}, ...]}``, points in that URDF link's frame (m). A link
    lumped into a moving link (e.g. ``tool0``) may be named; an empty list declares no capsule."""
    items = []
    for link, entries in spec.items():
        where = f"{key}.{link}"
        if link not in description.placements:
            raise RobotConfigError(f"{where}: unknown URDF link {link!r}; known: {sorted(description.placements)}")
        place = description.placements[link]
        if place.link < 0:
            raise RobotConfigError(f"{where}: link {link!r} is fixed to the world; capsules go on moving links "
                                   f"{list(description.link_names)} or links attached to them")
        if not isinstance(entries, Sequence) or isinstance(entries, (str, bytes)):
            raise RobotConfigError(f"{where}: expected a list of capsules, got {entries!r}")
        for k, e in enumerate(entries):
            at = f"{where}[{k}]"
            if not isinstance(e, Mapping):
                raise RobotConfigError(f"{at}: expected {{from, to, radius}} or {{center, radius}}, got {e!r}")
            unknown = sorted(set(e) - {"from", "to", "center", "radius"})
            if unknown:
                raise RobotConfigError(f"{at}: unknown key(s) {unknown}; known: from, to, center, radius")
            if "center" in e:
                if "from" in e or "to" in e:
                    raise RobotConfigError(f"{at}: give either center or from/to")
                a = b = _vector(e["center"], f"{at}.center")
            elif "from" in e and "to" in e:
                a, b = _vector(e["from"], f"{at}.from"), _vector(e["to"], f"{at}.to")
            else:
                raise RobotConfigError(f"{at}: needs from and to (or center)")
            r = e.get("radius")
            if not isinstance(r, (int, float)) or isinstance(r, bool) or not (math.isfinite(r) and r >= 0):
                raise RobotConfigError(f"{at}.radius: must be a number >= 0 m, got {r!r}")
            R, p = place.transform[:3, :3], place.transform[:3, 3]
            items.append((place.link, R @ a + p, R @ b + p, float(r), f"{link}/config{k}"))
    return CapsuleSet.of(items)


def build_capsules(description: SerialChainDescription, capsules: str | Mapping[str, Any] | None = "auto",
                   link_radius: float = 0.03) -> CapsuleSet:
    """The robot's capsules (see the module docstring for the rules).

    Args:
        capsules: ``auto`` (or None): per link, declared > URDF primitives > chain; ``chain``:
            the chain capsule on every link; ``urdf``: URDF primitives only; a mapping: capsules
            declared per URDF link, the other links by the ``auto`` rule.
        link_radius: radius of chain capsules, m.

    Raises:
        RobotConfigError: a bad declaration, an unknown mode, or no capsule at all.
    """
    declared = CapsuleSet.of([])
    mode = "auto" if capsules is None else capsules
    if isinstance(mode, Mapping):
        declared = declared_capsules(description, mode)
        declared_links = {description.placements[k].link for k in mode}
        mode = "auto"
    else:
        declared_links = set()
    if mode not in ("auto", "chain", "urdf"):
        raise RobotConfigError(f"robot.capsules: {mode!r} is not one of auto, chain, urdf or a mapping per link")
    chain = chain_capsules(description, link_radius)
    if mode == "chain":
        return chain
    urdf = drop_contained(urdf_capsules(description))
    items = []
    for j in range(description.n_joints):
        if j in declared_links:
            src = declared
        elif j in urdf.links or mode == "urdf":
            src = urdf
        else:
            src = chain
        items += [(j, src.points[i, 0], src.points[i, 1], src.radii[i], src.names[i])
                  for i in range(len(src)) if src.links[i] == j]
    out = drop_contained(CapsuleSet.of(items))
    if not len(out):
        raise RobotConfigError("robot.capsules: the robot has no collision capsule")
    return out


def _segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Distance between segments [p0, p1] and [q0, q1] (clamped closest points, Ericson §5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    if a <= 1e-18 and e <= 1e-18:
        return float(np.linalg.norm(r))
    if a <= 1e-18:
        s, t = 0.0, min(1.0, max(0.0, f / e))
    else:
        c = float(d1 @ r)
        if e <= 1e-18:
            s, t = min(1.0, max(0.0, -c / a)), 0.0
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0:
                s, t = min(1.0, max(0.0, -c / a)), 0.0
            elif t > 1:
                s, t = min(1.0, max(0.0, (b - c) / a)), 1.0
    return float(np.linalg.norm((p0 + s * d1) - (q0 + t * d2)))


def mesh_coverage(kinematics, q, margin: float = 0.0, points: int = 20000) -> dict[str, float]:
    """Per moving link with STL meshes: the fraction of points on its mesh surfaces
    (:func:`~nnmpc.robot.meshes.sample_surface`) inside the union of all the robot's capsules,
    grown by ``margin`` m, at the posture ``q`` (n,) rad.

    The union counts, not the link's own capsules: a URDF's collision primitives may split the
    arm differently from its meshes (Panda's link-2 capsule covers the joint-2 housing of the
    link-1 mesh)."""
    d = kinematics.description
    q = torch.as_tensor(q, dtype=torch.float64).reshape(1, -1)
    with torch.no_grad():
        f = kinematics.frames(q)
        seg = kinematics.capsule_segments(q, f)[0].numpy()
    radii = kinematics.capsule_radii.detach().numpy()
    out: dict[str, float] = {}
    for j, name in enumerate(d.link_names):
        local = [sample_surface(m, points) for m in d.meshes if m.link == j and m.path.suffix.lower() == ".stl"]
        if not local:
            continue
        R, o = f.rotations[0, j].numpy(), f.origins[0, j].numpy()
        v = np.concatenate(local) @ R.T + o
        inside = np.zeros(len(v), dtype=bool)
        for (a, b), r in zip(seg, radii, strict=True):
            ab = b - a
            denom = float(ab @ ab)
            t = np.zeros(len(v)) if denom == 0 else np.clip((v - a) @ ab / denom, 0.0, 1.0)
            inside |= np.linalg.norm(v - (a + t[:, None] * ab), axis=1) <= r + margin
        out[name] = float(inside.mean())
    return out


def adjacent_link_gaps(segments: np.ndarray, radii: np.ndarray, links: Sequence[int], n_links: int) -> np.ndarray:
    """(n − 1,) smallest surface distance between the capsules of links j and j+1 at one posture
    (segments (C, 2, 3) m in the world frame, e.g. ``kinematics.capsule_segments(q)[0]``); a value
    ≤ 0 means they touch or overlap, as links joined by a joint should. +inf where a link has none."""
    gaps = np.full(n_links - 1, np.inf)
    idx = [[i for i, link in enumerate(links) if link == j] for j in range(n_links)]
    for j in range(n_links - 1):
        for a in idx[j]:
            for b in idx[j + 1]:
                d = _segment_distance(*segments[a], *segments[b]) - radii[a] - radii[b]
                gaps[j] = min(gaps[j], d)
    return gaps


def fit_capsule(vertices: np.ndarray, axes: Sequence[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """The smallest-volume capsule, among axis candidates, that contains every point (V, 3) m.

    For each candidate axis (default: x, y, z and the principal axis of the points) the line
    runs through the centre of the points' bounding box in the plane across the axis, the radius
    is the largest distance from it, and the end points are pulled in as far as the end caps
    still contain every point. Returns (start, end, radius); a tool to declare capsules for
    robots whose collision shapes are meshes (the UR5's in ``conf/robot/ur5.yaml``)."""
    v = np.asarray(vertices, dtype=float)
    if axes is None:
        centred = v - v.mean(0)
        principal = np.linalg.svd(centred, full_matrices=False)[2][0]
        axes = [*np.eye(3), principal]
    best: tuple[float, np.ndarray, np.ndarray, float] | None = None
    for a in axes:
        a = np.asarray(a, float) / np.linalg.norm(a)
        basis = np.linalg.svd(np.eye(3) - np.outer(a, a))[0][:, :2]  # two unit vectors across a
        across = v @ basis
        centre = basis @ (0.5 * (across.min(0) + across.max(0)))
        t = v @ a
        d = np.linalg.norm(across - (centre @ basis), axis=1)
        r = float(d.max())
        reach = np.sqrt(np.maximum(r * r - d * d, 0.0))
        t0, t1 = float((t + reach).min()), float((t - reach).max())
        if t0 > t1:  # short: a sphere-like capsule around the middle
            tm = 0.5 * (t0 + t1)
            r = float(np.sqrt(d * d + (t - tm) ** 2).max())
            t0 = t1 = tm
        volume = math.pi * r * r * (t1 - t0) + 4.0 / 3.0 * math.pi * r**3
        if best is None or volume < best[0]:
            best = (volume, centre + t0 * a, centre + t1 * a, r)
    assert best is not None
    return best[1], best[2], best[3]
