"""What the closed loop writes to the recording: the static scene once, then one call per sample.

:func:`log_static_scene` logs what never changes (desired path, boxes, legend names and colours of
every series) and sends the layout (panels that have data, a camera that frames the arm and the
obstacles); it returns the :class:`SceneLayout` that :func:`log_sample` then uses every sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from nnmpc.adaptation.hooks import ReportsAPosterioriError
from nnmpc.viz.blueprint import build_blueprint, camera_for, panels
from nnmpc.viz.labels import JointLabels
from nnmpc.viz.rerun_logger import ROBOT_MESHES

#: Per-joint colours (RGB), joint i uses PALETTE[i % len]; lighter variants mark bounds.
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))
FORECAST_COLOR = (230, 60, 230)
TARGET_COLOR = (60, 220, 120)
DESIRED_POINT_RADIUS = 0.015  # m, marker of the desired point on a path


def joint_colors(n: int, lighten: float = 0.0) -> list[tuple[int, int, int]]:
    """n colours (RGB 0-255), mixed with white by ``lighten`` in [0, 1]."""
    out = []
    for i in range(int(n)):
        c = np.asarray(PALETTE[i % len(PALETTE)], dtype=np.float64)
        c = c + (255.0 - c) * float(lighten)
        out.append(tuple(int(round(x)) for x in c))
    return out  # type: ignore[return-value]


@dataclass
class SceneLayout:
    """What :func:`log_sample` needs to know about the scene (returned by :func:`log_static_scene`).

    labels: the arm's series labels. objects: names of the forecast objects (the moving spheres,
    then ``target`` when the target is forecast). desired_radius: marker radius of the desired
    point, m (the capture radius when it is a target). a_posteriori: |ε| and λ|e| are logged.
    note: the first event of the run (what the scenario holds), logged at sample 0.
    mesh_links: the entities (``world/robot/meshes/<link>``) posed at every sample and the
    0-based moving link of each (empty: the robot has no meshes).
    """

    labels: JointLabels
    objects: list[str] = field(default_factory=list)
    desired_radius: float = DESIRED_POINT_RADIUS
    a_posteriori: bool = False
    note: str = ""
    mesh_links: list[tuple[str, int]] = field(default_factory=list)


def _entity_name(name: str) -> str:
    """A URDF name as one entity-path part (letters, digits, ``_``, ``-``, ``.``)."""
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in str(name)) or "_"


def log_robot_meshes(logger, description) -> list[tuple[str, int]]:
    """Log the arm's meshes once (static): per moving link an entity ``world/robot/meshes/<link>``
    with each of its meshes as a child ``<urdf link>`` (an Asset3D placed in the link frame), and
    the parts fixed to the world (link −1) at their place. Returns (entity, moving link) of the
    entities :func:`log_sample` poses every sample; none for a robot without meshes."""
    meshes = description.meshes
    if not meshes:
        return []
    names = list(description.link_names)
    posed: dict[str, int] = {}
    fixed: list[str] = []
    used: set[str] = set()
    for mesh in meshes:
        parent = f"{ROBOT_MESHES}/{_entity_name(names[mesh.link] if mesh.link >= 0 else mesh.urdf_link)}"
        child = f"{parent}/{_entity_name(mesh.urdf_link)}"
        k, base = 1, child
        while child in used:  # several meshes on one URDF link
            child, k = f"{base}_{k}", k + 1
        used.add(child)
        logger.log_mesh(child, mesh.path, mesh.transform, mesh.scale)
        if mesh.link >= 0:
            posed[parent] = mesh.link
        elif parent not in fixed:
            fixed.append(parent)
    if fixed:
        logger.log_poses(fixed, np.broadcast_to(np.eye(3), (len(fixed), 3, 3)), np.zeros((len(fixed), 3)),
                         static=True)
    return list(posed.items())


def _scene_points(scenario, kinematics, theta0: Sequence[float]) -> np.ndarray:
    """Points (P, 3) m the camera must see: the arm at rest (and its base), the desired path, the
    boxes' corners and the spheres' centres over the run."""
    pts = [np.zeros((1, 3)), scenario.desired_path_points(200)]
    with torch.no_grad():
        seg = kinematics.capsule_segments(torch.as_tensor(list(theta0), dtype=torch.float64)[None])[0]
    pts.append(seg.reshape(-1, 3).numpy())
    for _, box in scenario.box_list:
        c, h = np.asarray(box.center), np.asarray(box.half_extents)
        pts += [c - h, c + h]
    for s in scenario.sphere_list:
        times = np.linspace(s.appear_at, scenario.duration, 100)
        centres = np.stack([s.position(float(t)) for t in times])
        pts += [centres - s.radius, centres + s.radius]
    return np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in pts])


def log_static_scene(logger, scenario, robot, adaptation=None) -> SceneLayout:
    """Log the static scene of a closed-loop run and send its layout.

    Args:
        logger: a :class:`~nnmpc.viz.RerunLogger`.
        scenario: the :class:`~nnmpc.scenarios.Scenario` (desired path, boxes, spheres, events).
        robot: the arm (``n_joints``, ``kinematics``, ``description.link_names``, ``input_name``).
        adaptation: the controller's adaptation optimizer (the a-posteriori panel is shown for
            optimizers that report it: :class:`~nnmpc.adaptation.hooks.ReportsAPosterioriError`).
    """
    labels = JointLabels.of_robot(robot)
    n = labels.n_joints
    layout = SceneLayout(labels, [s.name for s in scenario.sphere_list]
                         + (["target"] if scenario.target_is_moving_object else []),
                         float(scenario.capture_radius) if scenario.target_is_moving_object else DESIRED_POINT_RADIUS,
                         isinstance(adaptation, ReportsAPosterioriError))
    layout.note = scenario_note(scenario)
    layout.mesh_links = log_robot_meshes(logger, robot.description)
    logger.log_desired_path(scenario.desired_path_points())
    for name, box in scenario.box_list:
        logger.log_box(name, box.center, box.half_extents)
    colors, light = joint_colors(n), joint_colors(n, lighten=0.55)
    logger.log_series_style(labels.input_group, "u", labels.inputs, colors)
    logger.log_series_style("joints", "theta", labels.angles, colors)
    logger.log_series_style("joint_velocity", "theta_dot", labels.velocities, colors)
    logger.log_series_style("link_mass", "m", [f"m {name}" for name in labels.links], colors)
    logger.log_series_style("tracking", "D_P", ["D_P"])
    logger.log_series_style("clearance", "true", ["true (plant)"], [(214, 39, 40)])
    logger.log_series_style("clearance", "predicted_min", ["predicted min over horizon"], [(31, 119, 180)])
    logger.log_series_style("prediction", "one_step_error", ["‖e‖"])
    logger.log_series_style("lyapunov", "V_star", ["V*"])
    logger.log_series_style("ete", "log10_EtE", ["log10 E^T E"])
    if layout.a_posteriori:
        logger.log_series_style("a_posteriori", "eps", [f"|ε{i + 1}|" for i in range(n)], colors, width=2.0)
        logger.log_series_style("a_posteriori", "bound", [f"λ|e{i + 1}|" for i in range(n)], light, width=1.0)
    for name, color in zip(layout.objects, joint_colors(len(layout.objects)), strict=True):
        logger.log_series_style("forecast", name, [name], [color])
    camera = camera_for(_scene_points(scenario, robot.kinematics, scenario.theta0))
    logger.send_blueprint(build_blueprint(panels(labels, forecasts=bool(layout.objects),
                                                 a_posteriori=layout.a_posteriori,
                                                 link_mass=scenario.mass_event is not None), camera))
    return layout


def scenario_note(scenario) -> str:
    """One line on what a scenario holds: its name, length, obstacles, target, scheduled events."""
    parts = [f"scenario {scenario.name}: {scenario.duration:g} s"]
    obstacles = [name for name, _ in scenario.box_list] + [f"{s.name} (r={s.radius:g} m)" for s in scenario.sphere_list]
    parts.append("obstacles " + ", ".join(obstacles) if obstacles else "no obstacles")
    if scenario.target_is_moving_object:
        parts.append(f"moving target, caught within {scenario.capture_radius:g} m for {scenario.capture_hold:g} s")
    if scenario.mass_event is not None:
        m = scenario.mass_event
        parts.append(f"link {m.link} mass {m.delta:+g} kg at t={m.time:g} s")
    return "; ".join(parts)


def _finite(x: float) -> float:
    return float(x) if math.isfinite(float(x)) else math.nan


def log_sample(logger, layout: SceneLayout, k: int, t: float, *, kinematics, scenario, theta: torch.Tensor,
               theta_dot: torch.Tensor, ee: torch.Tensor, desired: np.ndarray | torch.Tensor, tracking_error: float,
               clearance: float, step, link_masses: torch.Tensor | None = None,
               forecast_error: np.ndarray | None = None, robot: int = 0) -> None:
    """Log sample k at time t s of robot ``robot`` of the batch: the arm (plant's true θ (n,) rad,
    θ̇ (n,) rad/s, EE (3,) m: its capsules, and its links' mesh poses where it has meshes), the
    desired point (3,) m, the spheres, the controller's predictions and every time series.

    ``step`` is the controller's :class:`~nnmpc.controller.ControlStep`; ``link_masses`` (n,) kg the
    plant's true masses; ``forecast_error`` (n_obj,) m the largest forecast error of each object
    over the horizon (layout.objects order)."""
    b = robot
    labels = layout.labels
    logger.set_step(k, t)
    if k == 0 and layout.note:
        logger.log_event(layout.note, level="INFO")
    with torch.no_grad():
        frames = kinematics.frames(theta[None])
        logger.log_robot(kinematics.capsule_segments(theta[None], frames)[0], kinematics.capsule_radii, ee)
        if layout.mesh_links:
            links = [link for _, link in layout.mesh_links]
            logger.log_poses([entity for entity, _ in layout.mesh_links], frames.rotations[0, links],
                             frames.origins[0, links])
    logger.log_point("world/desired/point", desired, radius=layout.desired_radius,
                     color=TARGET_COLOR if "target" in layout.objects else (80, 200, 80))
    for s, pos in zip(scenario.sphere_list, scenario.sphere_positions(t), strict=True):
        if np.isfinite(pos).all():
            logger.log_sphere(s.name, pos, s.radius)
    logger.log_strip("world/prediction/ee", step.solve.prediction.ee[b])
    if step.object_forecast is not None:
        for i, name in enumerate(layout.objects):
            logger.log_strip(f"world/prediction/{name}", step.object_forecast[b, :, i], color=FORECAST_COLOR,
                             markers=0.008)
    logger.log_scalars("tracking", {"D_P": tracking_error})
    logger.log_scalars("clearance", {"true": _finite(clearance),
                                     "predicted_min": float(step.solve.prediction.clearance[b].min())})
    logger.log_scalars(labels.input_group, {"u": step.u[b]})
    logger.log_scalars("joints", {"theta": theta})
    logger.log_scalars("joint_velocity", {"theta_dot": theta_dot})
    logger.log_scalars("solver", {"solve_ms": 1e3 * step.solve.solve_time})
    ete = float(step.ete[b])
    logger.log_scalars("prediction", {"one_step_error": math.sqrt(ete) if ete >= 0 else math.nan})
    logger.log_scalars("lyapunov", {"V_star": float(step.v_star[b])})
    logger.log_scalars("ete", {"log10_EtE": math.log10(ete) if ete > 0 else math.nan})
    if layout.a_posteriori:  # NaN while no update was made (too early, skipped)
        none = np.full(labels.n_joints, np.nan)
        eps, bound = step.a_posteriori_error, step.error_bound
        logger.log_scalars("a_posteriori", {"eps": none if eps is None else eps[b],
                                            "bound": none if bound is None else bound[b]})
    if link_masses is not None:
        logger.log_scalars("link_mass", {"m": link_masses})
    if forecast_error is not None:
        logger.log_scalars("forecast", dict(zip(layout.objects, np.asarray(forecast_error).reshape(-1), strict=True)))
