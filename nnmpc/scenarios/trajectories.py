"""Desired paths, moving-object motions and obstacle constants of the paper's scenarios (docs/model.md#scenarios).

All motion functions are pure and vectorised in time: ``t`` is a float or a tensor of any shape,
in seconds from the start of the run; they return positions of shape ``t.shape + (3,)`` in metres
in the world frame of docs/model.md#frames (origin at the shoulder, z up). The dtype is float64 unless ``t`` is
a floating-point tensor, whose dtype (and device) is kept; ``dtype`` overrides both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

__all__ = [
    "CUBE_A",
    "CUBE_C",
    "PAPER_SPHERE_RADIUS",
    "REACH_TARGET",
    "S1_RECTANGLE_CORNERS",
    "Box",
    "Sphere",
    "paper_sphere_center",
    "paper_target",
    "polygon_perimeter",
    "rectangle_duration",
    "rectangle_path",
]

Vec3 = tuple[float, float, float]

#: S1 rectangle in the plane x = 0.6 m, traversed in this order (docs/model.md#s1), m.
S1_RECTANGLE_CORNERS: tuple[Vec3, ...] = (
    (0.6, -0.3, 0.5),
    (0.6, 0.3, 0.5),
    (0.6, 0.3, 0.1),
    (0.6, -0.3, 0.1),
)

#: S0 static target point (docs/model.md#s0), m.
REACH_TARGET: Vec3 = (0.5, 0.3, 0.4)

#: Radius of the paper's moving sphere obstacle (docs/model.md#eq-50), m.
PAPER_SPHERE_RADIUS: float = 0.1


def _vec3(name: str, value: Sequence[float]) -> Vec3:
    vals = tuple(float(v) for v in value)
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return vals


@dataclass(frozen=True)
class Box:
    """Axis-aligned box obstacle (a cube when ``side`` is one number), docs/model.md#scenarios.

    Attributes:
        center: (x, y, z) m.
        side: edge length(s) in m: one number for a cube, or (sx, sy, sz).
    """

    center: Vec3
    side: float | Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3("center", self.center))
        if isinstance(self.side, int | float):
            sides = (float(self.side),) * 3
        else:
            sides = _vec3("side", self.side)
            object.__setattr__(self, "side", sides)
        if not all(s > 0 for s in sides):
            raise ValueError(f"box side lengths must be positive, got {self.side!r}")

    @property
    def sides(self) -> Vec3:
        """Edge lengths (sx, sy, sz), m."""
        if isinstance(self.side, tuple):
            return self.side
        s = float(self.side)
        return (s, s, s)

    @property
    def half_extents(self) -> Vec3:
        """Half edge lengths (hx, hy, hz), m."""
        sx, sy, sz = self.sides
        return (0.5 * sx, 0.5 * sy, 0.5 * sz)

    def center_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """Centre as a (3,) tensor, m."""
        return torch.tensor(self.center, dtype=dtype, device=device)

    def half_extents_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """Half extents as a (3,) tensor, m."""
        return torch.tensor(self.half_extents, dtype=dtype, device=device)


@dataclass(frozen=True)
class Sphere:
    """Sphere obstacle, docs/model.md#scenarios.

    Attributes:
        center: (x, y, z) m.
        radius: m, > 0.
    """

    center: Vec3
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vec3("center", self.center))
        object.__setattr__(self, "radius", float(self.radius))
        if not self.radius > 0:
            raise ValueError(f"sphere radius must be positive, got {self.radius!r}")

    def center_tensor(
        self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """Centre as a (3,) tensor, m."""
        return torch.tensor(self.center, dtype=dtype, device=device)


#: Cube A, static, in S1–S4 (docs/model.md#cubes).
CUBE_A = Box(center=(0.30, -0.20, 0.20), side=0.14)
#: Cube C, static, in S3 (docs/model.md#cubes).
CUBE_C = Box(center=(0.00, 0.00, 0.40), side=0.20)


def _time_tensor(t: float | torch.Tensor, dtype: torch.dtype | None) -> torch.Tensor:
    """t as a floating tensor: float64 by default, else t's floating dtype; ``dtype`` wins."""
    if isinstance(t, torch.Tensor):
        if dtype is None:
            dtype = t.dtype if t.is_floating_point() else torch.float64
        return t.to(dtype=dtype)
    return torch.as_tensor(t, dtype=dtype or torch.float64)


def polygon_perimeter(corners: Sequence[Sequence[float]] | torch.Tensor) -> float:
    """Length (m) of the closed polygon corners[0] → … → corners[-1] → corners[0]."""
    c = torch.as_tensor(corners, dtype=torch.float64)
    edges = torch.roll(c, -1, dims=0) - c
    return float(torch.linalg.vector_norm(edges, dim=-1).sum())


def rectangle_duration(
    corners: Sequence[Sequence[float]] | torch.Tensor = S1_RECTANGLE_CORNERS,
    hold: float = 10.0,
    speed: float = 0.04,
    laps: float = 2,
) -> float:
    """Time (s) at which :func:`rectangle_path` returns to corners[0] for good:
    hold + laps · perimeter / speed (110 s for the S1 defaults)."""
    return float(hold) + float(laps) * polygon_perimeter(corners) / float(speed)


def rectangle_path(
    t: float | torch.Tensor,
    corners: Sequence[Sequence[float]] | torch.Tensor = S1_RECTANGLE_CORNERS,
    hold: float = 10.0,
    speed: float = 0.04,
    laps: float = 2,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Desired EE point on the closed polygon path of scenarios S1, S2, S4 (docs/model.md#s1).

    Holds at corners[0] for ``hold`` s, then moves along corners[0] → corners[1] → … →
    corners[0] at constant ``speed`` for ``laps`` laps, then stays at corners[0]. With the S1
    defaults: perimeter 2.0 m, one lap 50 s, the run 110 s; corner 1 is reached at t = 25 s.

    Args:
        t: time(s), s, float or tensor of any shape (t < 0 gives corners[0]).
        corners: (M, 3) polygon vertices, m, M ≥ 2 (consecutive duplicates allowed).
        hold: initial hold, s, ≥ 0.
        speed: path speed, m/s, > 0.
        laps: number of laps, ≥ 0 (fractional laps stop part-way, then stay there).
        dtype: output dtype (default: float64, or t's floating dtype).

    Returns:
        (*t.shape, 3) desired points, m.
    """
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    if not hold >= 0:
        raise ValueError(f"hold must be non-negative, got {hold}")
    if not laps >= 0:
        raise ValueError(f"laps must be non-negative, got {laps}")
    tt = _time_tensor(t, dtype)
    c = torch.as_tensor(corners, dtype=tt.dtype, device=tt.device)
    if c.dim() != 2 or c.shape[0] < 2 or c.shape[1] != 3:
        raise ValueError(f"corners must have shape (M, 3) with M >= 2, got {tuple(c.shape)}")
    ends = torch.roll(c, -1, dims=0)
    lengths = torch.linalg.vector_norm(ends - c, dim=-1)  # (M,)
    perimeter = lengths.sum()
    if not float(perimeter) > 0:
        raise ValueError("corners must not all coincide (zero perimeter)")
    cum = torch.cat([lengths.new_zeros(1), torch.cumsum(lengths, 0)])  # (M + 1,)

    total = float(laps) * perimeter
    s = ((tt - hold) * speed).clamp(min=0.0)
    s = torch.minimum(s, total)  # arc length travelled, m
    # Position within the lap; the final corner of the run (s = total) maps back to corners[0].
    s_lap = torch.remainder(s, perimeter)
    edge = torch.searchsorted(cum[1:-1].contiguous(), s_lap.reshape(-1), right=True)
    edge = edge.reshape(s_lap.shape)
    frac = (s_lap - cum[edge]) / lengths[edge].clamp_min(torch.finfo(tt.dtype).tiny)
    frac = frac.clamp(0.0, 1.0).unsqueeze(-1)
    return c[edge] + frac * (ends[edge] - c[edge])


def paper_sphere_center(
    t: float | torch.Tensor, t0: float | torch.Tensor = 10.0, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """Centre of the paper's moving sphere obstacle, eqs. [50]–[51] with τ = t − t0 (docs/model.md#eq-50).

    x = R1 cos(0.01 π τ), y = R1 sin(0.01 π τ), z = −0.1 + R2 sin(0.05 π τ),
    R1 = 0.1 cos(0.06 π τ) + 0.5, R2 = 0.2 cos(0.01 π τ). The formula is applied for every t
    (before t0, τ < 0); its radius is :data:`PAPER_SPHERE_RADIUS`.

    Args:
        t: time(s), s, float or tensor of any shape.
        t0: start of the sphere's clock, s (the end of the 10 s hold); a tensor broadcast against
            t gives several clocks at once.
        dtype: output dtype (default: float64, or t's floating dtype).

    Returns:
        (*t.shape, 3) centres, m.
    """
    tau = _time_tensor(t, dtype) - t0
    r1 = 0.1 * torch.cos(0.06 * math.pi * tau) + 0.5
    r2 = 0.2 * torch.cos(0.01 * math.pi * tau)
    x = r1 * torch.cos(0.01 * math.pi * tau)
    y = r1 * torch.sin(0.01 * math.pi * tau)
    z = -0.1 + r2 * torch.sin(0.05 * math.pi * tau)
    return torch.stack([x, y, z], dim=-1)


def paper_target(t: float | torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Moving target of scenario S3, eqs. [52]–[53] as printed (docs/model.md#eq-52, #gap-eq-52).

    x = R3 cos(0.01 π t), y = R3 sin(0.01 π t), z = 0.5 + 0.2 cos(0.01 t) (no π, as printed),
    R3 = 0.2 cos(0.06 π t) + 0.5.

    Args:
        t: time(s), s, float or tensor of any shape.
        dtype: output dtype (default: float64, or t's floating dtype).

    Returns:
        (*t.shape, 3) target positions, m.
    """
    tt = _time_tensor(t, dtype)
    r3 = 0.2 * torch.cos(0.06 * math.pi * tt) + 0.5
    x = r3 * torch.cos(0.01 * math.pi * tt)
    y = r3 * torch.sin(0.01 * math.pi * tt)
    z = 0.5 + 0.2 * torch.cos(0.01 * tt)
    return torch.stack([x, y, z], dim=-1)
