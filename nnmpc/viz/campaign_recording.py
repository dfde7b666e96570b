"""A campaign's recording: the first ``campaign.record`` robots side by side, and the aggregate.

Each recorded robot b gets the single-run layout (:mod:`nnmpc.viz.rerun_logger`) under its own
entity paths, through a :class:`RobotLogger`:

    world/robot_<b>                 Transform3D, static: the robot's place in the row of robots
    world/robot_<b>/robot/links     ... everything a single run logs under ``world/``
    plots/<group>/<series>/robot_<b>  every time series of a single run, one per recorded robot
                                    (legend names end with ``robot b``); the panels show them all
    events                          the recorded robots' events, prefixed with ``robot b:``

and, over all B robots of the campaign (or shard), whatever B:

    plots/campaign/tracking/{median,p95}       D_P over the robots, m
    plots/campaign/clearance/{median,p05,min}  true clearance over the robots, m (p05: the 5 %
                                               closest to an obstacle)

so that the file grows with ``record`` and the run length, not with B.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nnmpc.viz.blueprint import Panel, build_blueprint, camera_for, panels
from nnmpc.viz.rerun_logger import RerunLogger
from nnmpc.viz.scene import SceneLayout, _scene_points, log_sample, log_static_scene

__all__ = ["AGGREGATE_PANELS", "CampaignLayout", "RobotLogger", "log_campaign_sample", "log_campaign_scene"]

#: the aggregate series' panels
AGGREGATE_PANELS = (Panel("campaign/tracking", "D_P over the robots (m)"),
                    Panel("campaign/clearance", "true clearance over the robots (m)"))
ROBOT_GAP = 0.4  # m between the scenes of neighbouring recorded robots


class _RobotStream:
    """The recording stream as one robot of a campaign writes to it: ``world/...`` entities go
    under ``world/robot_<b>/``, ``plots/...`` series get a ``robot_<b>`` child."""

    def __init__(self, rec: Any, robot: int):
        self._rec, self.robot = rec, robot

    def path(self, entity: str) -> str:
        if entity == "world" or entity.startswith("world/"):
            return f"world/robot_{self.robot}" + entity[len("world"):]
        if entity.startswith("plots/"):
            return f"{entity}/robot_{self.robot}"
        return entity

    def log(self, entity: str, *args: Any, **kwargs: Any) -> None:
        self._rec.log(self.path(entity), *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)


class RobotLogger(RerunLogger):
    """Robot ``robot``'s view of a campaign's recording ``parent``: every :class:`RerunLogger`
    method, its entities under the robot's paths (see the module docstring), the scene placed at
    ``offset`` (3,) m. Time, layout, flushing and closing stay with the parent."""

    def __init__(self, parent: RerunLogger, robot: int, offset: Sequence[float] = (0.0, 0.0, 0.0)):
        self.__dict__.update(parent.__dict__)
        self.robot = int(robot)
        self._trace = deque(maxlen=parent._trace.maxlen)
        self._blueprint_sent = True
        if parent._rec is not None:
            self._rec = _RobotStream(parent._rec, self.robot)  # type: ignore[assignment]
            parent._rec.log(f"world/robot_{self.robot}",
                            self._rr.Transform3D(translation=[float(x) for x in offset]), static=True)

    def send_blueprint(self, blueprint: Any) -> None:
        """The campaign's layout is the parent's (:func:`log_campaign_scene`)."""

    def set_step(self, step: int, sim_time: float) -> None:
        """The parent sets the time for every robot."""

    def flush(self) -> None:
        """The parent flushes."""

    def close(self) -> None:
        """The parent closes the recording."""

    def log_series_style(self, group: str, name: str, names: Sequence[str],
                         colors: Sequence[Sequence[int]] | None = None, width: float | None = None) -> None:
        super().log_series_style(group, name, [f"{n} robot {self.robot}" for n in names], colors, width)

    def log_event(self, text: str, level: str = "WARN") -> None:
        super().log_event(f"robot {self.robot}: {text}", level)


@dataclass
class CampaignLayout:
    """What :func:`log_campaign_sample` needs: the recorded robots' batch rows, their views and
    scene layouts, and the note logged at sample 0."""

    rows: list[int] = field(default_factory=list)
    views: list[RobotLogger] = field(default_factory=list)
    layouts: list[SceneLayout] = field(default_factory=list)
    note: str = ""


def _offsets(extent: np.ndarray, n: int) -> list[np.ndarray]:
    """Places (n, 3) m of n scenes of ``extent`` (3,) m in a grid of ⌈√n⌉ columns along y, rows
    along −x."""
    cols = max(1, math.ceil(math.sqrt(n)))
    step = extent[:2] + ROBOT_GAP
    return [np.array([-(i // cols) * step[0], (i % cols) * step[1], 0.0]) for i in range(n)]


def log_campaign_scene(logger: RerunLogger, scenarios: Sequence[Any], robot: Any, numbers: Sequence[int],
                       record: int, adaptation: Any = None) -> CampaignLayout:
    """Log the static scenes of the first ``record`` of B robots (their ``scenarios`` and campaign
    ``numbers``) side by side, the aggregate series' legends, and the campaign's layout."""
    rows = list(range(min(int(record), len(scenarios))))
    layout = CampaignLayout(rows, note=(f"campaign: {len(scenarios)} robots here (numbers {numbers[0]}.."
                                        f"{numbers[-1]}); the recording shows "
                                        + (", ".join(f"robot {numbers[i]}" for i in rows) if rows else "none")
                                        + " and the aggregate over all"))
    points = [_scene_points(scenarios[i], robot.kinematics, scenarios[i].theta0) for i in rows]
    extent = (np.max([p.max(0) - p.min(0) for p in points], axis=0) if points else np.ones(3))
    offsets = _offsets(extent, len(rows))
    for i, offset in zip(rows, offsets, strict=True):
        view = RobotLogger(logger, numbers[i], offset.tolist())
        layout.views.append(view)
        layout.layouts.append(log_static_scene(view, scenarios[i], robot, adaptation))
    logger.log_series_style("campaign/tracking", "median", ["median D_P"], [(31, 119, 180)], width=2.0)
    logger.log_series_style("campaign/tracking", "p95", ["p95 D_P"], [(214, 39, 40)])
    logger.log_series_style("campaign/clearance", "median", ["median clearance"], [(31, 119, 180)], width=2.0)
    logger.log_series_style("campaign/clearance", "p05", ["p5 clearance"], [(255, 127, 14)])
    logger.log_series_style("campaign/clearance", "min", ["min clearance"], [(214, 39, 40)])
    shown: list[Panel] = list(AGGREGATE_PANELS)
    if rows:
        first = layout.layouts[0]
        shown += panels(first.labels, forecasts=bool(first.objects), a_posteriori=first.a_posteriori,
                        link_mass=scenarios[0].mass_event is not None)
    camera = camera_for(np.concatenate([p + o for p, o in zip(points, offsets, strict=True)])) if rows else None
    logger.send_blueprint(build_blueprint(shown, camera))
    return layout


def log_campaign_sample(logger: RerunLogger, layout: CampaignLayout, k: int, t: float, *, kinematics: Any,
                        scenarios: Sequence[Any], theta: Any, theta_dot: Any, ee: Any, desired: np.ndarray,
                        tracking_error: np.ndarray, clearance: np.ndarray, step: Any, link_masses: Any,
                        forecast_error: np.ndarray | None) -> None:
    """Sample k at t s: the recorded robots (rows of the batch tensors: θ (B, n), θ̇, EE (B, 3),
    desired (B, 3), tracking error (B,) m, true clearance (B,) m, the controller's step, link
    masses (B, n), forecast errors (B, n_obj)) and the aggregate series over all B robots."""
    logger.set_step(k, t)
    if k == 0 and layout.note:
        logger.log_event(layout.note, level="INFO")
    for row, view, scene in zip(layout.rows, layout.views, layout.layouts, strict=True):
        log_sample(view, scene, k, t, kinematics=kinematics, scenario=scenarios[row], theta=theta[row],
                   theta_dot=theta_dot[row], ee=ee[row], desired=desired[row],
                   tracking_error=float(tracking_error[row]), clearance=float(clearance[row]), step=step,
                   link_masses=link_masses[row], forecast_error=None if forecast_error is None else forecast_error[row],
                   robot=row)
    dp = np.asarray(tracking_error, dtype=np.float64)
    cl = np.asarray(clearance, dtype=np.float64)
    cl = cl[np.isfinite(cl)]
    logger.log_scalars("campaign/tracking", {"median": float(np.median(dp)), "p95": float(np.percentile(dp, 95))})
    if cl.size:
        logger.log_scalars("campaign/clearance", {"median": float(np.median(cl)), "p05": float(np.percentile(cl, 5)),
                                                  "min": float(cl.min())})
