"""The built world against the robot, before a run: start angles inside the joint limits, no
mass change that makes a mass negative, no obstacle through the arm at t = 0, desired points the
arm can reach (a moving target's path is warned about). One :class:`ConfigError` lists every
problem (per robot for a campaign, :func:`~nnmpc.errors.robot_errors`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from nnmpc.errors import ConfigError, robot_errors
from nnmpc.geometry import link_obstacle_distances
from nnmpc.scenarios.grid import GRID_TOL, n_samples

REACH_TOLERANCE_M = 0.01
"""A desired point farther than this from every configuration the arm can take is out of reach."""
REACH_POINTS = 32
"""Desired points of a path checked for reach (spread along it)."""


def _ee_and_jacobian(kinematics: Any, q: Any) -> tuple[Any, Any]:
    """End-effector positions (B, 3) m and their Jacobian (B, 3, n) at q (B, n) rad: for revolute
    joints column j is a_j × (p_ee − o_j) from the joint frames; forward differences otherwise."""
    frames = kinematics.frames(q)
    axes, origins = getattr(frames, "axes", None), getattr(frames, "origins", None)
    if axes is not None and origins is not None:
        return frames.ee, torch.linalg.cross(axes, frames.ee[:, None] - origins, dim=-1).transpose(1, 2)
    n, h = q.shape[1], 1e-6
    eye = torch.eye(n, dtype=q.dtype)
    ee = kinematics.ee_position(torch.cat([q[None], q[None] + h * eye[:, None]], 0).reshape(-1, n))
    ee = ee.reshape(n + 1, -1, 3)
    return ee[0], ((ee[1:] - ee[0]) / h).permute(1, 2, 0)


def reach_distances(kinematics: Any, lower: Any, upper: Any, points: Any, q0: Any | None = None,
                    starts: int = 16, iterations: int = 30, seed: int = 0) -> Any:
    """Distance (P,) m from each point (P, 3) m to the nearest end-effector position the arm
    reaches with joint angles inside [lower, upper] (n,) rad.

    Damped least squares on the end-effector error from ``starts`` starting configurations per
    point (``q0`` (n,) and seeded uniform draws inside the limits), each step projected onto the
    limits; the best start counts. An upper bound of the true distance, tight once the iteration
    has converged (it stops early once every point is reached to 0.1 mm).
    """
    pts = torch.as_tensor(points, dtype=torch.float64).reshape(-1, 3)
    lo = torch.as_tensor(lower, dtype=torch.float64)
    hi = torch.as_tensor(upper, dtype=torch.float64)
    n, P = lo.shape[0], pts.shape[0]
    g = torch.Generator().manual_seed(seed)
    q = lo + (hi - lo) * torch.rand(P, starts, n, generator=g, dtype=torch.float64)
    if q0 is not None:
        q[:, 0] = torch.as_tensor(q0, dtype=torch.float64).clamp(lo, hi)
    q = q.reshape(P * starts, n)
    target = pts.repeat_interleave(starts, 0)
    damping = 1e-4 * torch.eye(n, dtype=torch.float64)
    with torch.no_grad():
        for _ in range(iterations):
            ee, J = _ee_and_jacobian(kinematics, q)
            err = target - ee
            if bool((torch.linalg.vector_norm(err, dim=-1).reshape(P, starts).min(1).values < 1e-4).all()):
                break
            Jt = J.transpose(1, 2)
            dq = torch.linalg.solve(Jt @ J + damping, Jt @ err[..., None])[..., 0]
            q = torch.minimum(torch.maximum(q + dq.clamp(-0.5, 0.5), lo), hi)
        dist = torch.linalg.vector_norm(target - kinematics.ee_position(q), dim=-1)
    return dist.reshape(P, starts).min(1).values


def _capsule_radii(kinematics: Any, n_capsules: int) -> Any:
    radii = getattr(kinematics, "capsule_radii", None)
    if radii is None:
        radii = torch.full((n_capsules,), float(kinematics.capsule_radius), dtype=torch.float64)
    return torch.as_tensor(radii, dtype=torch.float64)


def _capsule_link_names(kinematics: Any, description: Any, n_capsules: int) -> list[str]:
    links = getattr(kinematics, "capsule_links", None)
    names = list(description.link_names)
    if links is None:
        return names[:n_capsules] + [f"capsule {i}" for i in range(len(names), n_capsules)]
    return [names[int(i)] for i in links]


def _intersections_at_start(robot: Any, scenario: Any, theta0: Any) -> list[str]:
    """Obstacles (boxes, and spheres present at t = 0) that the arm's capsules penetrate at θ0."""
    kin = robot.kinematics
    with torch.no_grad():
        seg = kin.capsule_segments(theta0[None])
        radii = _capsule_radii(kin, seg.shape[1])
        centers = torch.as_tensor(scenario.sphere_positions(0.0))[None] if scenario.sphere_list else None
        present = [s.appear_at <= GRID_TOL for s in scenario.sphere_list]
        s_radii = torch.as_tensor(scenario.sphere_radii()) if scenario.sphere_list else None
        if centers is not None:
            centers = torch.nan_to_num(centers, nan=1.0e6)
        bc, bh = scenario.box_arrays()
        box_c = torch.as_tensor(bc)[None] if len(bc) else None
        box_h = torch.as_tensor(bh) if len(bh) else None
        d = link_obstacle_distances(seg, radii, centers, s_radii, box_c, box_h)[0]  # (C, S + K)
    names = [f"scenario.spheres.{s.name}" for s in scenario.sphere_list] + [f"scenario.boxes.{n}"
                                                                           for n, _ in scenario.box_list]
    keep = present + [True] * len(scenario.box_list)
    links = _capsule_link_names(kin, robot.description, seg.shape[1])
    out = []
    for j, name in enumerate(names):
        if not keep[j]:
            continue
        depth, c = d[:, j].min(0)
        if float(depth) < 0:
            out.append(f"{name} intersects {links[int(c)]} of the arm at t = 0 (scenario.theta0="
                       f"{[round(float(x), 4) for x in theta0]}): {-100 * float(depth):.1f} cm deep; allowed "
                       "obstacles clear of the arm at the start (move the obstacle or change scenario.theta0)")
    return out


def _reach_checks(robot: Any, scenario: Any, cfg: DictConfig, theta0: Any) -> tuple[list[str], list[str]]:
    """(errors, warnings) for desired points the arm cannot reach."""
    T = float(cfg.sample_time)
    times = np.arange(n_samples(float(scenario.duration), T)) * T
    pts = np.asarray(scenario.reference_at(times), dtype=np.float64).reshape(-1, 3)
    _, first = np.unique(np.round(pts, 4), axis=0, return_index=True)
    first = np.sort(first)
    if len(first) > REACH_POINTS:  # a path: points spread along it (corners and edges alike)
        first = first[np.unique(np.linspace(0, len(first) - 1, REACH_POINTS).round().astype(int))]
    desc = robot.description
    dist = reach_distances(robot.kinematics, desc.lower, desc.upper, pts[first], theta0).numpy()
    far = dist > REACH_TOLERANCE_M
    if not far.any():
        return [], []
    worst = int(np.argmax(dist))
    p = [round(float(x), 3) for x in pts[first][worst]]
    t_worst = float(times[first][worst])
    kind = scenario.reference_kind
    uniq = first
    if kind == "point":
        msg = (f"scenario.reference.point={p} is out of reach: about {dist[worst]:.2f} m from the nearest point "
               "the end effector reaches within the joint limits; allowed points the arm can reach")
        return [msg], []
    what = f"{int(far.sum())} of {len(uniq)} desired points checked along it"
    detail = f"the farthest, {p} at t = {t_worst:g} s, is about {dist[worst]:.2f} m from the nearest reachable point"
    if kind == "rectangle":
        return [f"scenario.reference (rectangle): {what} are out of reach; {detail}; allowed a path the arm "
                "can reach"], []
    return [], [f"scenario.reference ({kind}): {what} are out of reach (the arm can only follow them); {detail}"]


def validate_world(cfg: DictConfig, robot: Any, scenario: Any | None) -> list[str]:
    """Check the built ``robot`` and ``scenario`` (None for ``job=open_loop``) against each other;
    raise :class:`ConfigError` listing every problem, else return warnings to log.

    Start angles (``scenario.theta0``, ``plant.theta0``) inside the joint limits; the mass
    change leaves every mass >= 0; no obstacle present at t = 0 intersects the arm at θ0; every
    desired point of a path (point, rectangle) within reach, a moving target's path warned about.
    """
    errors, warnings = _world_problems(cfg, robot, scenario, {})
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
    return warnings


def validate_worlds(cfg: DictConfig, robot: Any, scenarios: Any, robots: Any = None) -> list[str]:
    """:func:`validate_world` for each robot's scenario of a campaign (``robots``: their numbers,
    default 0, 1, ...): one :class:`ConfigError` naming the robots (:func:`robot_errors`), else
    the warnings (each once). Robots with the same reference share its reach check."""
    scenarios = list(scenarios)
    robots = list(range(len(scenarios))) if robots is None else list(robots)
    messages: list[tuple[int, str]] = []
    warnings: list[str] = []
    reach: dict[str, tuple[list[str], list[str]]] = {}
    for b, scenario in zip(robots, scenarios, strict=True):
        errors, warn = _world_problems(cfg, robot, scenario, reach)
        messages += [(b, e) for e in errors]
        warnings += [w for w in warn if w not in warnings]
    if messages:
        raise ConfigError("invalid config:\n  " + "\n  ".join(robot_errors(messages, len(scenarios))))
    return warnings


def _world_problems(cfg: DictConfig, robot: Any, scenario: Any | None,
                    reach: dict[str, tuple[list[str], list[str]]]) -> tuple[list[str], list[str]]:
    """(errors, warnings) of :func:`validate_world`; ``reach`` caches reach checks by reference."""
    desc = robot.description
    lower, upper = desc.lower.tolist(), desc.upper.tolist()
    errors: list[str] = []
    warnings: list[str] = []
    key = "scenario.theta0" if scenario is not None else "plant.theta0"
    raw = scenario.theta0 if scenario is not None else cfg.plant.theta0
    theta0 = torch.tensor([float(x) for x in raw], dtype=torch.float64)
    for j, (v, lo, hi) in enumerate(zip(theta0.tolist(), lower, upper, strict=True)):
        if not lo <= v <= hi:
            errors.append(f"{key}[{j}]={v!r} is invalid: allowed [{lo:.4f}, {hi:.4f}] rad "
                          f"(the limits of {desc.joint_names[j]})")
    if scenario is not None:
        ev = scenario.mass_event
        if ev is not None:
            mass = float(robot.link_masses[ev.link - 1])
            if mass + ev.delta < 0:
                mkey = "scenario.mass_delta" if scenario.mass_delta is not None else "scenario.mass_change.delta"
                errors.append(f"{mkey}={ev.delta!r} is invalid: link {ev.link} ({desc.link_names[ev.link - 1]}) has "
                              f"{mass:g} kg, so its mass would become {mass + ev.delta:g} kg; allowed >= {-mass:g} kg")
        if not errors:
            errors += _intersections_at_start(robot, scenario, theta0)
            ref = repr((scenario.reference_kind, getattr(scenario, "point", None), getattr(scenario, "corners", None),
                        dict(scenario.reference), scenario.duration))
            if ref not in reach:
                reach[ref] = _reach_checks(robot, scenario, cfg, theta0)
            reach_err, reach_warn = reach[ref]
            errors += reach_err
            warnings += reach_warn
    return errors, warnings
