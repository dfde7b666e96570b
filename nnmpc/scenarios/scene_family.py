"""Scene families drawn per robot for an arm: a random rectangle within reach and obstacles placed
on that draw's obstacle-free motion (README "Scene families", issue 20 item 4).

A scenario config whose ``_target_`` is :func:`scene_family` is drawn, for robot b of a campaign,
from its own generator (:func:`nnmpc.scenarios.families.generator` with the key
``scenario.family``), in this order:

1. **The rectangle.** A centre uniform in ``center_low``–``center_high`` (m, base frame), a plane
   whose normal is uniform on the unit sphere and an in-plane rotation uniform in [0, 2π), side
   lengths uniform in ``side`` (m); traversed at a speed uniform in ``speed`` (m/s) after ``hold``
   s at its first corner, for as many (fractional) laps as fill the run.
2. **The obstacle-free motion.** A kinematic pre-pass along the reference at the sample times:
   damped least squares on the tool position from θ0 (:func:`free_motion`), the joints kept
   ``limit_margin`` rad inside their limits, with a null-space pull toward θ0 of gain
   ``posture_gain`` (the controller's posture term; 0 for arms without it). The draw is kept only
   if this motion tracks the whole path after the hold within ``ik_tolerance`` m: every corner and
   edge is reachable from θ0 without leaving the limits.
3. **A static box** (a cube, side uniform in ``box.side``) placed against capsule ``link`` (the
   forearm) at a path fraction uniform in ``box.path_fraction`` of the motion: on the capsule's
   axis at a fraction uniform in [0.2, 0.8] of its length, moved out along a random direction
   normal to the axis until it penetrates the capsule by a depth uniform in ``box.depth`` (m).
4. **A moving sphere** (radius uniform in ``sphere.radius``) in linear motion at a speed uniform in
   ``sphere.speed``, in a random direction normal to the link's axis, whose centre passes through
   the link's axis at a time uniform in ``sphere.cross_fraction`` of the motion; it appears (is
   measured by the controller and present in the plant) ``sphere.lead`` s (uniform) before that.

Each placement is checked against the obstacle-free motion (:class:`FamilyChecks`): the obstacle
meets the swept capsules (signed distance < 0); it stays at least ``tool_margin`` m from the tool
path (the box from every reference point; the sphere from the reference within
``sphere.window`` s of each time after its appearance); it keeps a distance from the arm when it first
exists: ``box.start_margin`` m at θ0 (the box is there from the start), ``sphere.appear_margin``
m from the free motion's arm when the sphere appears. A
placement that fails is drawn again from the same generator (up to ``placement_tries``); a
rectangle whose placements all fail, or whose free motion fails, is drawn again (up to
``tries``): the draw of robot b depends on (seed, b) alone.

The plant ``mismatch`` and the rest of the scenario keys pass through to
:class:`~nnmpc.scenarios.Scenario` (their distributions are drawn per robot as usual).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from nnmpc.geometry import link_obstacle_distances
from nnmpc.scenarios.families import generator, plain
from nnmpc.scenarios.scenario import Scenario, ScenarioConfigError, scenario_float
from nnmpc.scenarios.trajectories import polygon_perimeter, rectangle_path

__all__ = ["FamilyChecks", "FreeMotion", "SceneFamily", "free_motion", "scene_family"]

#: the generator key of a robot's family draw
FAMILY_KEY = "scenario.family"

_RANGES = ("center_low", "center_high")
_PAIRS = {"side": "m", "speed": "m/s"}
_BOX_PAIRS = {"side": "m", "depth": "m", "path_fraction": "of the motion"}
_SPHERE_PAIRS = {"radius": "m", "speed": "m/s", "cross_fraction": "of the motion", "lead": "s"}


def _pair(key: str, value: object, unit: str, lo: float = 0.0, strict: bool = False,
          hi: float = math.inf) -> tuple[float, float]:
    """A range [a, b] with lo <= a <= b <= hi (lo < a with ``strict``)."""
    allowed = f"[lo, hi] with {lo:g} {'<' if strict else '<='} lo <= hi" + (f" <= {hi:g}" if hi < math.inf else "")
    allowed += f" ({unit})"
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ScenarioConfigError(f"{key}={plain(value)!r} is invalid: allowed {allowed}")
    a, b = (scenario_float(key, v, allowed) for v in value)
    if not ((a > lo if strict else a >= lo) and a <= b <= hi):
        raise ScenarioConfigError(f"{key}={[a, b]!r} is invalid: allowed {allowed}")
    return a, b


def _vec3(key: str, value: object) -> np.ndarray:
    allowed = "3 numbers [x, y, z], m"
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 3:
        raise ScenarioConfigError(f"{key}={plain(value)!r} is invalid: allowed {allowed}")
    return np.array([scenario_float(key, v, allowed) for v in value])


def _known(key: str, node: Mapping[str, object], known: Sequence[str]) -> None:
    unknown = [k for k in node if k not in known]
    if unknown:
        raise ScenarioConfigError(f"{key}: unknown key(s) {unknown}: allowed {list(known)}")


@dataclass(frozen=True)
class FreeMotion:
    """The obstacle-free motion of a draw at the sample times: times (K,) s, the reference (K, 3)
    m, joint angles (K, n) rad, the capsule segments (K, C, 2, 3) m and the tracking residual
    (K,) m."""

    times: np.ndarray
    reference: np.ndarray
    theta: np.ndarray
    segments: np.ndarray
    residual: np.ndarray


@dataclass(frozen=True)
class FamilyChecks:
    """What one robot's draw was checked for (m; negative distances are penetrations).

    Attributes:
        tries: rectangles drawn until one passed (1: the first did).
        ik_residual_m: the free motion's worst tool error after the hold.
        box_free_depth_m: the box's smallest signed distance to the free motion's capsules (< 0:
            the obstacle-free motion runs into it).
        box_tool_clearance_m: the box's distance to the nearest point of the tool path.
        box_start_clearance_m: the box's distance to the arm at θ0.
        sphere_free_depth_m: the sphere's smallest signed distance to the free motion's capsules
            at the same times.
        sphere_tool_clearance_m: the sphere's smallest surface distance to the tool reference
            within ``sphere.window`` s of each time after it appears.
        sphere_appear_clearance_m: the sphere's distance to the free motion's arm when it appears.
        box_time_s, sphere_cross_s, sphere_appear_s: when the free motion meets the box, when the
            sphere crosses the link, when the sphere appears.
    """

    tries: int
    ik_residual_m: float
    box_free_depth_m: float
    box_tool_clearance_m: float
    box_start_clearance_m: float
    sphere_free_depth_m: float
    sphere_tool_clearance_m: float
    sphere_appear_clearance_m: float
    box_time_s: float
    sphere_cross_s: float
    sphere_appear_s: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def _jacobian(kinematics: Any, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Tool positions (B, 3) m and their Jacobian (B, 3, n) at q (B, n) rad (revolute joints:
    column j is a_j × (p − o_j))."""
    f = kinematics.frames(q)
    J = torch.linalg.cross(f.axes, f.ee[:, None] - f.origins, dim=-1).transpose(1, 2)
    return f.ee, J


def _dls_step(kinematics: Any, q: torch.Tensor, target: torch.Tensor, q0: torch.Tensor, posture_gain: float,
              damping: float, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """One damped-least-squares step for B configurations q (B, n) toward tool targets (B, 3):
    dq = Jᵀ(JJᵀ + λ²I)⁻¹ e + (I − J⁺J) k (θ0 − q), clipped to 0.3 rad and to [lo, hi]; returns
    the new q and the tool error (B,) m before the step."""
    ee, J = _jacobian(kinematics, q)
    e = target - ee
    Jt = J.transpose(1, 2)
    eye3 = torch.eye(3, dtype=q.dtype)
    pinv = Jt @ torch.linalg.solve(J @ Jt + damping**2 * eye3, eye3.expand(q.shape[0], 3, 3))
    null = torch.eye(q.shape[1], dtype=q.dtype) - pinv @ J
    dq = (pinv @ e[..., None])[..., 0] + (null @ (posture_gain * (q0 - q))[..., None])[..., 0]
    return torch.minimum(torch.maximum(q + dq.clamp(-0.3, 0.3), lo), hi), torch.linalg.vector_norm(e, dim=-1)


def free_motion(arm: Any, theta0: Sequence[float], reference: np.ndarray, times: np.ndarray,
                posture_gain: float, limit_margin: float, damping: float = 1e-3,
                first_iterations: int = 200, stride: int = 5, iterations: int = 3) -> FreeMotion:
    """The obstacle-free motion along ``reference`` (K, 3) m at ``times`` (K,) s, from θ0.

    Damped least squares on the tool position (:func:`_dls_step`: the posture-keeping motion the
    controller makes without obstacles), the joints kept ``limit_margin`` rad inside the limits:
    ``first_iterations`` steps to the first point, then ``iterations`` steps per point at every
    ``stride``-th sample in sequence (the branch of the motion follows from θ0), then
    ``iterations`` steps at every sample at once from the interpolated coarse motion.
    """
    kin = arm.kinematics
    desc = arm.description
    lo = desc.lower.to(torch.float64) + limit_margin
    hi = desc.upper.to(torch.float64) - limit_margin
    q0 = torch.as_tensor(list(theta0), dtype=torch.float64)[None]
    ref = torch.as_tensor(reference, dtype=torch.float64)
    K = ref.shape[0]
    coarse = list(range(0, K, stride)) + ([K - 1] if (K - 1) % stride else [])
    with torch.no_grad():
        q = q0.clone()
        knots = []
        for i, k in enumerate(coarse):
            for _ in range(first_iterations if i == 0 else iterations):
                q, err = _dls_step(kin, q, ref[k: k + 1], q0, posture_gain, damping, lo, hi)
                if float(err[0]) < 1e-5:
                    break
            knots.append(q[0])
        knot_q = torch.stack(knots)  # (M, n) at the coarse samples
        idx = torch.arange(K, dtype=torch.float64)
        pos = torch.as_tensor(coarse, dtype=torch.float64)
        j = torch.searchsorted(pos, idx, right=True).clamp(1, len(coarse) - 1) if len(coarse) > 1 else None
        if j is None:
            theta = knot_q.expand(K, -1).clone()
        else:
            w = ((idx - pos[j - 1]) / (pos[j] - pos[j - 1]))[:, None].clamp(0.0, 1.0)
            theta = knot_q[j - 1] + w * (knot_q[j] - knot_q[j - 1])
        for _ in range(iterations):
            theta, _ = _dls_step(kin, theta, ref, q0, posture_gain, damping, lo, hi)
        ee = kin.ee_position(theta)
        segments = kin.capsule_segments(theta)
    residual = torch.linalg.vector_norm(ee - ref, dim=-1)
    return FreeMotion(np.asarray(times, dtype=np.float64), np.asarray(reference, dtype=np.float64),
                      theta.numpy(), segments.numpy(), residual.numpy())


def _box_distances(segments: np.ndarray, radii: torch.Tensor, center: np.ndarray, half: float) -> np.ndarray:
    """Signed distances (K, C) m between capsules (K, C, 2, 3) and one cube."""
    seg = torch.as_tensor(segments, dtype=torch.float64)
    c = torch.as_tensor(center, dtype=torch.float64).reshape(1, 1, 3)
    h = torch.full((1, 3), float(half), dtype=torch.float64)
    with torch.no_grad():
        return link_obstacle_distances(seg, radii, None, None, c, h)[..., 0].numpy()


def _box_distances_batch(segments: np.ndarray, radii: torch.Tensor, centers: np.ndarray, half: float) -> np.ndarray:
    """Signed distances (B,) m between capsules (B, 1, 2, 3) and cubes at centres (B, 3)."""
    seg = torch.as_tensor(np.ascontiguousarray(segments), dtype=torch.float64)
    c = torch.as_tensor(centers, dtype=torch.float64)[:, None]
    h = torch.full((1, 3), float(half), dtype=torch.float64)
    with torch.no_grad():
        return link_obstacle_distances(seg, radii, None, None, c, h)[:, 0, 0].numpy()


def _sphere_distances(segments: np.ndarray, radii: torch.Tensor, centers: np.ndarray, radius: float) -> np.ndarray:
    """Signed distances (K, C) m between capsules (K, C, 2, 3) and a sphere at centres (K, 3)."""
    seg = torch.as_tensor(segments, dtype=torch.float64)
    c = torch.as_tensor(centers, dtype=torch.float64)[:, None]
    with torch.no_grad():
        r = torch.tensor([float(radius)], dtype=torch.float64)
        return link_obstacle_distances(seg, radii, c, r)[..., 0].numpy()


def _point_box_distance(points: np.ndarray, center: np.ndarray, half: float) -> np.ndarray:
    """Distance (P,) m from points (P, 3) to an axis-aligned cube (0 inside)."""
    d = np.maximum(np.abs(points - center) - half, 0.0)
    return np.linalg.norm(d, axis=-1)


def _normal_to(axis: np.ndarray, angle: float) -> np.ndarray:
    """The unit vector normal to ``axis`` at ``angle`` rad about it."""
    a = axis / max(float(np.linalg.norm(axis)), 1e-12)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, ref)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    return math.cos(angle) * u + math.sin(angle) * v


class SceneFamily:
    """The ``family`` block of a scene-family scenario, checked (every key's range here), and the
    draw of one robot's scene from it (see the module docstring for the keys and the order).

    Raises:
        ScenarioConfigError: a bad or unknown key, naming it (``scenario.family.box.depth``).
    """

    KEYS = ("center_low", "center_high", "side", "speed", "hold", "z_min", "link", "posture_gain",
            "limit_margin", "ik_tolerance", "tool_margin", "tries", "placement_tries",
            "sample_time", "box", "sphere")
    BOX_KEYS = ("side", "depth", "path_fraction", "start_margin")
    SPHERE_KEYS = ("radius", "speed", "cross_fraction", "lead", "window", "appear_margin")

    def __init__(self, node: Mapping[str, object], duration: float, n_capsules: int):
        key = FAMILY_KEY
        node = plain(node)
        if not isinstance(node, Mapping):
            raise ScenarioConfigError(f"{key}={node!r} is invalid: allowed a mapping of the family's keys "
                                      f"{list(self.KEYS)}")
        _known(key, node, self.KEYS)
        self.center_low = _vec3(f"{key}.center_low", node.get("center_low"))
        self.center_high = _vec3(f"{key}.center_high", node.get("center_high"))
        if not np.all(self.center_low <= self.center_high):
            raise ScenarioConfigError(f"{key}.center_low={self.center_low.tolist()!r} is invalid: allowed <= "
                                      f"{key}.center_high={self.center_high.tolist()!r} per axis")
        self.side = _pair(f"{key}.side", node.get("side", [0.15, 0.30]), "m", strict=True)
        self.speed = _pair(f"{key}.speed", node.get("speed", [0.03, 0.08]), "m/s", strict=True)
        self.hold = scenario_float(f"{key}.hold", node.get("hold", 3.0), "a time >= 0 s")
        if not 0.0 <= self.hold < duration:
            raise ScenarioConfigError(f"{key}.hold={self.hold!r} is invalid: allowed [0, duration={duration:g}) s")
        self.duration = float(duration)
        self.z_min = scenario_float(f"{key}.z_min", node.get("z_min", 0.1), "a height, m")
        link = node.get("link")
        if isinstance(link, bool) or not isinstance(link, int) or not 0 <= link < n_capsules:
            raise ScenarioConfigError(f"{key}.link={link!r} is invalid: allowed a capsule index in 0..{n_capsules - 1} "
                                      "(the arm's collision capsules, 0-based: the link the obstacles are put on)")
        self.link = link
        self.posture_gain = scenario_float(f"{key}.posture_gain", node.get("posture_gain", 0.0), ">= 0 (1/step)")
        self.limit_margin = scenario_float(f"{key}.limit_margin", node.get("limit_margin", 0.05), ">= 0 rad")
        self.ik_tolerance = scenario_float(f"{key}.ik_tolerance", node.get("ik_tolerance", 0.002), "> 0 m")
        self.tool_margin = scenario_float(f"{key}.tool_margin", node.get("tool_margin", 0.12), ">= 0 m")
        for name in ("posture_gain", "limit_margin", "tool_margin"):
            if getattr(self, name) < 0:
                raise ScenarioConfigError(f"{key}.{name}={getattr(self, name)!r} is invalid: allowed >= 0")
        if not self.ik_tolerance > 0:
            raise ScenarioConfigError(f"{key}.ik_tolerance={self.ik_tolerance!r} is invalid: allowed > 0 m")
        self.tries = self._count(f"{key}.tries", node.get("tries", 20))
        self.placement_tries = self._count(f"{key}.placement_tries", node.get("placement_tries", 20))
        self.sample_time = scenario_float(f"{key}.sample_time", node.get("sample_time", 0.1), "> 0 s")
        if not self.sample_time > 0:
            raise ScenarioConfigError(f"{key}.sample_time={self.sample_time!r} is invalid: allowed > 0 s")
        box: Mapping[str, Any] = node.get("box") or {}  # type: ignore[assignment]
        sphere: Mapping[str, Any] = node.get("sphere") or {}  # type: ignore[assignment]
        for name, sub, known in (("box", box, self.BOX_KEYS), ("sphere", sphere, self.SPHERE_KEYS)):
            if not isinstance(sub, Mapping):
                raise ScenarioConfigError(f"{key}.{name}={sub!r} is invalid: allowed a mapping of {list(known)}")
            _known(f"{key}.{name}", sub, known)
        self.box_side = _pair(f"{key}.box.side", box.get("side", [0.08, 0.12]), "m", strict=True)
        self.box_depth = _pair(f"{key}.box.depth", box.get("depth", [0.02, 0.05]), "m")
        self.box_fraction = _pair(f"{key}.box.path_fraction", box.get("path_fraction", [0.1, 0.9]),
                                  "of the motion", hi=1.0)
        self.sphere_radius = _pair(f"{key}.sphere.radius", sphere.get("radius", [0.05, 0.08]), "m", strict=True)
        self.sphere_speed = _pair(f"{key}.sphere.speed", sphere.get("speed", [0.03, 0.08]), "m/s", strict=True)
        self.sphere_fraction = _pair(f"{key}.sphere.cross_fraction", sphere.get("cross_fraction", [0.3, 0.9]),
                                     "of the motion", hi=1.0)
        self.sphere_lead = _pair(f"{key}.sphere.lead", sphere.get("lead", [2.0, 4.0]), "s")
        self.box_start_margin = scenario_float(f"{key}.box.start_margin", box.get("start_margin", 0.02), ">= 0 m")
        self.sphere_window = scenario_float(f"{key}.sphere.window", sphere.get("window", 1.0), ">= 0 s")
        self.sphere_appear_margin = scenario_float(f"{key}.sphere.appear_margin", sphere.get("appear_margin", 0.10),
                                                   ">= 0 m")
        for name, value in (("box.start_margin", self.box_start_margin), ("sphere.window", self.sphere_window),
                            ("sphere.appear_margin", self.sphere_appear_margin)):
            if value < 0:
                raise ScenarioConfigError(f"{key}.{name}={value!r} is invalid: allowed >= 0")

    @staticmethod
    def _count(key: str, value: object) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ScenarioConfigError(f"{key}={value!r} is invalid: allowed an integer >= 1")
        return value

    # --- the draw ---------------------------------------------------------------------------
    def times(self) -> np.ndarray:
        """The sample times (K,) s of the run."""
        k = int(math.floor(self.duration / self.sample_time + 1e-9))
        return np.arange(k + 1) * self.sample_time

    def rectangle(self, rng: np.random.Generator) -> tuple[np.ndarray, float, float]:
        """Corners (4, 3) m, speed m/s and laps of one drawn rectangle."""
        center = rng.uniform(self.center_low, self.center_high)
        normal = rng.normal(size=3)
        normal /= max(float(np.linalg.norm(normal)), 1e-12)
        u = _normal_to(normal, float(rng.uniform(0.0, 2.0 * math.pi)))
        v = np.cross(normal, u)
        a, b = rng.uniform(*self.side), rng.uniform(*self.side)
        corners = np.stack([center + sa * 0.5 * a * u + sb * 0.5 * b * v
                            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        speed = float(rng.uniform(*self.speed))
        laps = speed * (self.duration - self.hold) / polygon_perimeter(torch.as_tensor(corners))
        return corners, speed, laps

    def draw(self, arm: Any, theta0: Sequence[float], seed: int, robot: int
             ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], FamilyChecks, FreeMotion]:
        """Robot ``robot``'s reference, boxes and spheres (scenario config mappings), its checks
        and its obstacle-free motion.

        Raises:
            ScenarioConfigError: no rectangle passed the checks within ``tries`` draws.
        """
        rng = generator(seed, robot, FAMILY_KEY)
        times = self.times()
        radii = torch.as_tensor(arm.kinematics.capsule_radii, dtype=torch.float64)
        q0 = torch.as_tensor(list(theta0), dtype=torch.float64)[None]
        with torch.no_grad():
            start_segments = arm.kinematics.capsule_segments(q0).numpy()
        moving = times >= self.hold
        reasons: list[str] = []
        for attempt in range(1, self.tries + 1):
            corners, speed, laps = self.rectangle(rng)
            if corners[:, 2].min() < self.z_min:
                reasons.append("below z_min")
                continue
            ref = rectangle_path(torch.as_tensor(times), torch.as_tensor(corners), hold=self.hold, speed=speed,
                                 laps=laps).numpy()
            free = free_motion(arm, theta0, ref, times, self.posture_gain, self.limit_margin)
            residual = float(free.residual[moving].max())
            if residual > self.ik_tolerance:
                reasons.append(f"free motion {100 * residual:.1f} cm off the path")
                continue
            box = self._place_box(rng, free, radii, start_segments)
            sphere = self._place_sphere(rng, free, radii) if box is not None else None
            if box is None or sphere is None:
                reasons.append("no obstacle placement passed")
                continue
            (box_center, box_side, box_checks), (start, velocity, t_cross, radius, appear, sphere_checks) = box, sphere
            reference = {"kind": "rectangle", "corners": corners.tolist(), "hold": self.hold, "speed": speed,
                         "laps": laps}
            boxes = {"box": {"center": box_center.tolist(), "side": box_side}}
            spheres = {"sphere": {"radius": radius, "appear_at": appear,
                                  "motion": {"kind": "linear", "start": start.tolist(), "velocity": velocity.tolist(),
                                             "t0": t_cross}}}
            checks = FamilyChecks(
                tries=attempt, ik_residual_m=residual, box_free_depth_m=box_checks[0],
                box_tool_clearance_m=box_checks[1], box_start_clearance_m=box_checks[2],
                sphere_free_depth_m=sphere_checks[0], sphere_tool_clearance_m=sphere_checks[1],
                sphere_appear_clearance_m=sphere_checks[2], box_time_s=box_checks[3], sphere_cross_s=sphere_checks[3],
                sphere_appear_s=sphere_checks[4])
            return reference, boxes, spheres, checks, free
        counts = {r: reasons.count(r) for r in dict.fromkeys(reasons)}
        raise ScenarioConfigError(f"{FAMILY_KEY}: robot {robot} (seed {seed}): no draw passed the checks in "
                                  f"{self.tries} tries ({counts}); allowed a family whose rectangles the arm "
                                  "can follow (move center_low/center_high inward, shrink side) and whose "
                                  "obstacles fit (lower tool_margin, box.start_margin, sphere.appear_margin)")

    def _motion_index(self, rng: np.random.Generator, fraction: tuple[float, float]) -> int:
        """A sample index at a drawn fraction of the motion after the hold."""
        t = self.hold + rng.uniform(*fraction) * (self.duration - self.hold)
        return int(round(t / self.sample_time))

    def _place_box(self, rng: np.random.Generator, free: FreeMotion, radii: torch.Tensor,
                   start_segments: np.ndarray) -> tuple[np.ndarray, float, tuple[float, ...]] | None:
        """(centre (3,), side, (free depth, tool clearance, start clearance, time)) of a box on the
        link at a drawn path fraction, or None when no placement passed."""
        for _ in range(self.placement_tries):
            k = min(self._motion_index(rng, self.box_fraction), len(free.times) - 1)
            p0, p1 = free.segments[k, self.link]
            p = p0 + rng.uniform(0.2, 0.8) * (p1 - p0)
            direction = _normal_to(p1 - p0, float(rng.uniform(0.0, 2.0 * math.pi)))
            side = float(rng.uniform(*self.box_side))
            depth = float(rng.uniform(*self.box_depth))
            half = 0.5 * side
            r = float(radii[self.link])
            # the signed distance to the link grows with the offset along ``direction``: the
            # smallest offset on a 1 mm grid at which the penetration is no deeper than ``depth``
            offsets = np.arange(0.0, r + 2.0 * side + depth, 0.001)
            seg = np.broadcast_to(free.segments[k, self.link], (len(offsets), 1, 2, 3))
            d = _box_distances_batch(seg, radii[self.link: self.link + 1], p + offsets[:, None] * direction, half)
            center = p + offsets[min(int(np.argmax(d >= -depth)), len(offsets) - 1)] * direction
            if center[2] - half < 0.0:
                continue
            free_depth = float(_box_distances(free.segments, radii, center, half).min())
            tool = float(_point_box_distance(free.reference, center, half).min())
            start = float(_box_distances(start_segments, radii, center, half).min())
            if free_depth < 0 and tool >= self.tool_margin and start >= self.box_start_margin:
                return center, side, (free_depth, tool, start, float(free.times[k]))
        return None

    def _place_sphere(self, rng: np.random.Generator, free: FreeMotion, radii: torch.Tensor
                      ) -> tuple[np.ndarray, np.ndarray, float, float, float, tuple[float, ...]] | None:
        """(position at the crossing (3,), velocity (3,), crossing time, radius, appearance time, (free depth, tool
        clearance, appearance clearance, crossing time, appearance time)) of a sphere crossing
        the link, or None when no placement passed."""
        T = self.sample_time
        times = free.times
        for _ in range(self.placement_tries):
            k = min(self._motion_index(rng, self.sphere_fraction), len(times) - 1)
            p0, p1 = free.segments[k, self.link]
            p = p0 + rng.uniform(0.2, 0.8) * (p1 - p0)
            velocity = float(rng.uniform(*self.sphere_speed)) * _normal_to(p1 - p0, float(rng.uniform(0, 2 * math.pi)))
            radius = float(rng.uniform(*self.sphere_radius))
            t_cross = float(times[k])
            appear = math.ceil((t_cross - float(rng.uniform(*self.sphere_lead))) / T - 1e-9) * T
            appear = round(max(appear, T), 9)
            here = times >= appear - 1e-9
            centers = p[None] + (times[:, None] - t_cross) * velocity[None]
            d = _sphere_distances(free.segments[here], radii, centers[here], radius)
            free_depth = float(d.min())
            appear_clear = float(d[0].min())
            w = int(round(self.sphere_window / T))
            ref = free.reference
            idx = np.nonzero(here)[0]
            tool = math.inf
            for shift in range(-w, w + 1):
                j = np.clip(idx + shift, 0, len(times) - 1)
                tool = min(tool, float((np.linalg.norm(centers[idx] - ref[j], axis=-1) - radius).min()))
            if free_depth < 0 and tool >= self.tool_margin and appear_clear >= self.sphere_appear_margin:
                return (p, velocity, t_cross, radius, appear,
                        (free_depth, tool, appear_clear, t_cross, appear))
        return None


def scene_family(name: str, duration: float, arm: Any, family: Mapping[str, object],
                 theta0: Sequence[float], seed: int = 0, robot: int = 0, **scenario: Any) -> Scenario:
    """Robot ``robot``'s scenario of a scene family: its drawn rectangle, box and sphere
    (:class:`SceneFamily`), and the other scenario keys as given (``mismatch``, ``faults``, ...).

    Args:
        arm: the robot (an :class:`~nnmpc.robot.arm.ActuatedArm`; the config passes ``${robot}``).
        family: the family's keys (:class:`SceneFamily`).
        scenario: the other keys of :class:`~nnmpc.scenarios.Scenario` (no ``reference``,
            ``boxes`` or ``spheres``: the family draws them).

    The returned scenario has the draw's checks as ``family_checks`` (:class:`FamilyChecks`).
    """
    taken = [k for k in ("reference", "boxes", "spheres") if k in scenario]
    if taken:
        raise ScenarioConfigError(f"scenario: {taken} cannot be given to a scene family (scenario.family draws "
                                  "them per robot)")
    spec = SceneFamily(family, float(duration), int(arm.kinematics.n_capsules))
    reference, boxes, spheres, checks, _ = spec.draw(arm, theta0, int(seed), int(robot))
    out = Scenario(name=name, duration=float(duration), reference=reference, boxes=boxes, spheres=spheres,
                   theta0=tuple(float(x) for x in theta0), seed=int(seed), robot=int(robot), **plain(scenario))
    out.family_checks = checks  # type: ignore[attr-defined]
    return out
