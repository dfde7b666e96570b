"""How obstacles and targets move, declared in config (docs/model.md#campaigns).

A motion is one class with ``position(t) -> (..., 3)`` m for times t s (a float or an array of any
shape, vectorised), built from a config mapping by :func:`make_motion`:

- ``{kind: static, center}``
- ``{kind: linear, start, velocity, t0: 0}``: start + velocity (t − t0)
- ``{kind: circle, center, radius, axis: [0, 0, 1], angular_speed, phase: 0, t0: 0}``: a circle
  about ``axis`` through ``center``, at angle phase + angular_speed (t − t0) (rad, rad/s)
- ``{kind: lissajous, center, amplitudes, frequencies, phases, t0: 0}``: per axis
  center_i + a_i sin(2π f_i (t − t0) + φ_i) (m, Hz, rad)
- ``{kind: waypoints, times, points, interpolation: linear | cubic}``: through the points at the
  times, held at the ends (cubic: a natural cubic spline)
- ``{kind: paper_sphere, t0: 10}``: the paper's sphere [50]–[51] with its clock started at t0
- ``{kind: paper_target}``: the paper's target [52]–[53]

Every number may be drawn per robot in a campaign (see :mod:`nnmpc.scenarios.families`): by the
time a motion is built its values are plain numbers. Errors name the key and what is allowed.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from nnmpc.errors import ConfigError
from nnmpc.scenarios.trajectories import paper_sphere_center, paper_target

__all__ = ["MOTIONS", "Circle", "Linear", "Lissajous", "Motion", "PaperSphere", "PaperTarget", "Static",
           "Waypoints", "make_motion"]


def _vec(key: str, value: Any, n: int = 3) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{key}={value!r} is invalid: allowed {n} finite numbers") from exc
    if v.shape != (n,) or not np.isfinite(v).all():
        raise ConfigError(f"{key}={value!r} is invalid: allowed {n} finite numbers")
    return v


def _motion_float(key: str, value: Any, positive: bool = False) -> float:
    """``value`` as a finite float (> 0 with ``positive``); else a ConfigError naming ``key``."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{key}={value!r} is invalid: allowed a finite number") from exc
    if not math.isfinite(v) or (positive and not v > 0):
        raise ConfigError(f"{key}={value!r} is invalid: allowed a finite number{' > 0' if positive else ''}")
    return v


def _times(t: float | np.ndarray) -> np.ndarray:
    return np.asarray(t, dtype=np.float64)


class Motion(ABC):
    """A path in space, p(t) (m)."""

    @abstractmethod
    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Positions (*t.shape, 3) m at times t s."""

    @classmethod
    def positions(cls, motions: Sequence[Motion], t: np.ndarray) -> np.ndarray:
        """Positions (M, *t.shape, 3) m of M motions of this class at the same times t s (one
        call per motion; a class whose motions differ only in parameters may batch them)."""
        return np.stack([m.position(t) for m in motions])


class Static(Motion):
    """Fixed at ``center`` (3,) m."""

    def __init__(self, center: Sequence[float], key: str = "motion"):
        self.center = _vec(f"{key}.center", center)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.center, (*_times(t).shape, 3)).copy()


class Linear(Motion):
    """start + velocity (t − t0): constant velocity (m, m/s, s)."""

    def __init__(self, start: Sequence[float], velocity: Sequence[float], t0: float = 0.0, key: str = "motion"):
        self.start, self.velocity = _vec(f"{key}.start", start), _vec(f"{key}.velocity", velocity)
        self.t0 = _motion_float(f"{key}.t0", t0)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return self.start + (_times(t) - self.t0)[..., None] * self.velocity


class Circle(Motion):
    """A circle of ``radius`` m about ``axis`` through ``center``: angle phase + ω (t − t0)."""

    def __init__(self, center: Sequence[float], radius: float, angular_speed: float,
                 axis: Sequence[float] = (0.0, 0.0, 1.0), phase: float = 0.0, t0: float = 0.0, key: str = "motion"):
        self.center = _vec(f"{key}.center", center)
        self.radius = _motion_float(f"{key}.radius", radius, positive=True)
        self.omega = _motion_float(f"{key}.angular_speed", angular_speed)
        a = _vec(f"{key}.axis", axis)
        if not np.linalg.norm(a) > 0:
            raise ConfigError(f"{key}.axis={list(axis)!r} is invalid: allowed a non-zero vector")
        a = a / np.linalg.norm(a)
        ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        self.u = np.cross(a, ref)
        self.u /= np.linalg.norm(self.u)
        self.v = np.cross(a, self.u)
        self.phase, self.t0 = _motion_float(f"{key}.phase", phase), _motion_float(f"{key}.t0", t0)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        ang = (self.phase + self.omega * (_times(t) - self.t0))[..., None]
        return self.center + self.radius * (np.cos(ang) * self.u + np.sin(ang) * self.v)


class Lissajous(Motion):
    """center_i + a_i sin(2π f_i (t − t0) + φ_i) per axis (m, Hz, rad)."""

    def __init__(self, center: Sequence[float], amplitudes: Sequence[float], frequencies: Sequence[float],
                 phases: Sequence[float] = (0.0, 0.0, 0.0), t0: float = 0.0, key: str = "motion"):
        self.center = _vec(f"{key}.center", center)
        self.amplitudes = _vec(f"{key}.amplitudes", amplitudes)
        self.frequencies = _vec(f"{key}.frequencies", frequencies)
        self.phases, self.t0 = _vec(f"{key}.phases", phases), _motion_float(f"{key}.t0", t0)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        tau = (_times(t) - self.t0)[..., None]
        return self.center + self.amplitudes * np.sin(2.0 * math.pi * self.frequencies * tau + self.phases)


class Waypoints(Motion):
    """Through ``points`` (K, 3) m at ``times`` (K,) s, increasing; held before the first and after
    the last. ``interpolation``: ``linear`` or ``cubic`` (a natural cubic spline, C²)."""

    def __init__(self, times: Sequence[float], points: Sequence[Sequence[float]], interpolation: str = "linear",
                 key: str = "motion"):
        ts = np.asarray(times, dtype=np.float64).reshape(-1)
        pts = np.asarray(points, dtype=np.float64)
        if ts.size < 2 or not np.isfinite(ts).all() or np.any(np.diff(ts) <= 0):
            raise ConfigError(f"{key}.times={list(times)!r} is invalid: allowed >= 2 increasing finite times, s")
        if pts.shape != (ts.size, 3) or not np.isfinite(pts).all():
            raise ConfigError(f"{key}.points: expected {ts.size} points [x, y, z] (one per time), got shape "
                              f"{pts.shape}")
        if interpolation not in ("linear", "cubic"):
            raise ConfigError(f"{key}.interpolation={interpolation!r} is invalid: allowed linear or cubic")
        self.times, self.points, self.interpolation = ts, pts, interpolation
        if interpolation == "cubic":
            from scipy.interpolate import CubicSpline  # ~0.35 s to import: only cubic waypoints load it

            self._spline = CubicSpline(ts, pts, axis=0, bc_type="natural")

    def position(self, t: float | np.ndarray) -> np.ndarray:
        tt = np.clip(_times(t), self.times[0], self.times[-1])
        if self.interpolation == "cubic":
            return np.asarray(self._spline(tt))
        flat = tt.reshape(-1)
        out = np.stack([np.interp(flat, self.times, self.points[:, i]) for i in range(3)], -1)
        return out.reshape(*tt.shape, 3)


class PaperSphere(Motion):
    """The paper's moving sphere, eqs. [50]–[51], with its clock started at ``t0`` s."""

    def __init__(self, t0: float = 10.0, key: str = "motion"):
        self.t0 = _motion_float(f"{key}.t0", t0)

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return paper_sphere_center(torch.as_tensor(_times(t)), t0=self.t0).numpy()

    @classmethod
    def positions(cls, motions: Sequence[Motion], t: np.ndarray) -> np.ndarray:
        """All M spheres' clocks in one evaluation of eqs. [50]–[51] (M, *t.shape, 3)."""
        t0 = torch.tensor([m.t0 for m in motions], dtype=torch.float64)  # type: ignore[attr-defined]
        times = torch.as_tensor(_times(t), dtype=torch.float64)
        return paper_sphere_center(times.unsqueeze(0), t0=t0.view(-1, *([1] * times.dim()))).numpy()


class PaperTarget(Motion):
    """The paper's moving target, eqs. [52]–[53] as printed."""

    def __init__(self, key: str = "motion"):
        pass

    def position(self, t: float | np.ndarray) -> np.ndarray:
        return paper_target(torch.as_tensor(_times(t))).numpy()


#: the motions by ``kind``
MOTIONS: dict[str, Callable[..., Motion]] = {
    "static": Static, "linear": Linear, "circle": Circle, "lissajous": Lissajous, "waypoints": Waypoints,
    "paper_sphere": PaperSphere, "paper_target": PaperTarget,
}


def make_motion(spec: Mapping[str, Any] | str, key: str = "motion") -> Motion:
    """The motion of a config mapping ``{kind: ..., ...}`` (a bare kind string for those without
    options); ``key`` is the config path used in error messages."""
    if isinstance(spec, str):
        spec = {"kind": spec}
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if kind not in MOTIONS:
        raise ConfigError(f"{key}.kind={kind!r} is invalid: allowed one of {sorted(MOTIONS)}")
    try:
        return MOTIONS[kind](**spec, key=key)
    except TypeError as exc:
        raise ConfigError(f"{key}: {exc}".replace("__init__()", f"(motion {kind!r})")) from exc
