"""The recording's default layout: the 3D scene with its camera, the time-series panels, the events.

:func:`panels` lists the time-series panels (one per ``plots/<group>``, titled with their units);
:func:`camera_for` frames a set of scene points; :func:`build_blueprint` puts them together:

    ┌──────────────────────────┬───────────────────────────┐
    │ scene (world, z up)      │ grid of time-series panels │
    ├──────────────────────────┤                           │
    │ events (text log)        │                           │
    └──────────────────────────┴───────────────────────────┘
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from nnmpc.viz.labels import JointLabels

#: Direction from the scene's centre to the default eye (matplotlib's default 3D view: azimuth −60°, elevation 30°).
EYE_DIRECTION = (0.45, -0.75, 0.5)
#: Vertical field of view the framing distance assumes, rad (Rerun's 3D view default is close).
FIELD_OF_VIEW = math.radians(60.0)


@dataclass(frozen=True)
class Panel:
    """One time-series view over ``plots/<group>/**``."""

    group: str
    title: str

    @property
    def origin(self) -> str:
        return f"plots/{self.group}"


@dataclass(frozen=True)
class Camera:
    """An orbital eye: position and look target (m, world frame), z up."""

    position: tuple[float, float, float]
    look_target: tuple[float, float, float]


def panels(labels: JointLabels, forecasts: bool = True, a_posteriori: bool = True,
           link_mass: bool = True) -> list[Panel]:
    """The time-series panels of a closed-loop run, in display order.

    ``forecasts``: the scenario has forecast objects; ``a_posteriori``: the adaptation is the
    Lyapunov law (|ε| and its bound λ|e| exist); ``link_mass``: show the link masses (a mass
    change is scheduled). Panels without data are left out rather than drawn empty."""
    out = [
        Panel("tracking", "tracking error D_P (m)"),
        Panel("clearance", "clearance (m)"),
        Panel(labels.input_group, labels.input_title),
        Panel("joints", "joint angles θ (rad)"),
        Panel("joint_velocity", "joint velocities (rad/s)"),
        Panel("solver", "solve time (ms)"),
        Panel("prediction", "1-step error ‖e‖ (rad)"),
    ]
    if forecasts:
        out.append(Panel("forecast", "forecast error (m)"))
    out += [Panel("lyapunov", "V* = cost + E^T E"), Panel("ete", "log10 E^T E (rad²)")]
    if a_posteriori:
        out.append(Panel("a_posteriori", "|ε| ≤ λ|e| (rad)"))
    if link_mass:
        out.append(Panel("link_mass", "link masses (kg)"))
    return out


def camera_for(points: np.ndarray, direction: Sequence[float] = EYE_DIRECTION, margin: float = 1.15) -> Camera:
    """An eye that sees every point of ``points`` (P, 3) m: it looks at the centre of their
    bounding box from ``direction``, far enough that the bounding sphere (radius × ``margin``)
    fits the field of view."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        p = np.zeros((1, 3))
    lo, hi = p.min(axis=0), p.max(axis=0)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.1) * margin
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    eye = center + d * radius / math.sin(0.5 * FIELD_OF_VIEW)
    return Camera(tuple(float(x) for x in eye), tuple(float(x) for x in center))  # type: ignore[arg-type]


def build_blueprint(series: Iterable[Panel], camera: Camera | None = None, events: bool = True):
    """The ``rerun.blueprint.Blueprint``: the 3D scene (with ``camera`` if given) and the events
    log on the left, the panels in a grid on the right."""
    import rerun.blueprint as rrb  # rerun loads on first use, after RerunLogger set its allocator's env

    eye = None
    if camera is not None:
        eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=list(camera.position),
                                look_target=list(camera.look_target), eye_up=[0.0, 0.0, 1.0])
    scene = rrb.Spatial3DView(origin="world", name="scene (z up)", eye_controls=eye)
    left = rrb.Vertical(scene, rrb.TextLogView(origin="events", name="events"), row_shares=[4, 1]) if events \
        else scene
    grid = rrb.Grid(*[rrb.TimeSeriesView(origin=p.origin, name=p.title) for p in series])
    return rrb.Blueprint(rrb.Horizontal(left, grid, column_shares=[1, 1]), collapse_panels=True)
