"""Tests of nnmpc.scenarios.trajectories (docs/model.md#scenarios): paths, moving objects, obstacle constants."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from nnmpc.scenarios.trajectories import (
    CUBE_A,
    CUBE_C,
    PAPER_SPHERE_RADIUS,
    S1_RECTANGLE_CORNERS,
    Box,
    Sphere,
    paper_sphere_center,
    paper_target,
    polygon_perimeter,
    rectangle_duration,
    rectangle_path,
)

F64 = torch.float64
C0, C1, C2, C3 = (torch.tensor(c, dtype=F64) for c in S1_RECTANGLE_CORNERS)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _p(t: float) -> torch.Tensor:
    return rectangle_path(t)


# ----------------------------------------------------------------------------- rectangle


def test_s1_rectangle_geometry_and_duration():
    assert polygon_perimeter(S1_RECTANGLE_CORNERS) == pytest.approx(2.0, abs=1e-12)
    assert rectangle_duration() == pytest.approx(110.0, abs=1e-9)
    assert rectangle_duration(laps=1, hold=0.0) == pytest.approx(50.0, abs=1e-9)


@pytest.mark.parametrize(
    ("t", "expected"),
    [
        (0.0, (0.6, -0.3, 0.5)),  # hold
        (5.0, (0.6, -0.3, 0.5)),
        (10.0, (0.6, -0.3, 0.5)),  # hold ends
        (22.5, (0.6, 0.2, 0.5)),  # 12.5 s along the first 0.6 m edge: y = -0.3 + 0.5
        (25.0, (0.6, 0.3, 0.5)),  # corner 1 after 15 s
        (30.0, (0.6, 0.3, 0.3)),  # half-way down the 0.4 m edge
        (35.0, (0.6, 0.3, 0.1)),  # corner 2
        (50.0, (0.6, -0.3, 0.1)),  # corner 3
        (55.0, (0.6, -0.3, 0.3)),
        (60.0, (0.6, -0.3, 0.5)),  # one lap done
        (72.5, (0.6, 0.2, 0.5)),  # second lap, same place as at 22.5
        (110.0, (0.6, -0.3, 0.5)),  # two laps done
        (200.0, (0.6, -0.3, 0.5)),  # stays
        (-3.0, (0.6, -0.3, 0.5)),  # before the run
    ],
)
def test_rectangle_values_at_hand_computed_times(t, expected):
    p = _p(t)
    assert p.shape == (3,) and p.dtype == F64
    torch.testing.assert_close(p, torch.tensor(expected, dtype=F64), rtol=0, atol=1e-12)


def test_rectangle_speed_along_edges_and_hold():
    # Central differences well inside each edge of both laps: |v| = 0.04 m/s, direction of edge.
    dt = 1e-3
    edges = [(C0, C1, 10.0, 25.0), (C1, C2, 25.0, 35.0), (C2, C3, 35.0, 50.0), (C3, C0, 50.0, 60.0)]
    for lap in range(2):
        for a, b, t_start, t_end in edges:
            ts = torch.linspace(t_start + 0.1, t_end - 0.1, 17, dtype=F64) + 50.0 * lap
            v = (rectangle_path(ts + dt) - rectangle_path(ts - dt)) / (2 * dt)
            direction = (b - a) / torch.linalg.vector_norm(b - a)
            torch.testing.assert_close(v, 0.04 * direction.expand_as(v), rtol=0, atol=1e-9)
    # Zero velocity during the hold and after the run.
    for t in (2.0, 9.0, 115.0, 300.0):
        v = (_p(t + dt) - _p(t - dt)) / (2 * dt)
        assert float(v.abs().max()) == 0.0


def test_rectangle_continuous_and_on_polygon():
    ts = torch.linspace(-5.0, 130.0, 135001, dtype=F64)
    p = rectangle_path(ts)
    assert p.shape == (ts.numel(), 3)
    step = torch.linalg.vector_norm(p[1:] - p[:-1], dim=-1)
    # Never faster than 0.04 m/s (dt = 1 ms): no jumps at corners, lap ends or the hold end.
    assert float(step.max()) <= 0.04 * 1e-3 * (1 + 1e-9)
    # Every point lies on the rectangle's boundary in the plane x = 0.6.
    assert torch.allclose(p[:, 0], torch.full_like(p[:, 0], 0.6))
    y, z = p[:, 1], p[:, 2]
    on_edge = (
        ((y + 0.3).abs() < 1e-12)
        | ((y - 0.3).abs() < 1e-12)
        | ((z - 0.5).abs() < 1e-12)
        | ((z - 0.1).abs() < 1e-12)
    )
    assert bool(on_edge.all())
    assert float(y.min()) >= -0.3 - 1e-12 and float(y.max()) <= 0.3 + 1e-12


def test_rectangle_vectorised_equals_scalar_and_keeps_shape():
    g = torch.Generator().manual_seed(0)
    ts = torch.rand(4, 5, generator=g, dtype=F64) * 130.0 - 5.0
    p = rectangle_path(ts)
    assert p.shape == (4, 5, 3)
    for i in range(4):
        for j in range(5):
            torch.testing.assert_close(p[i, j], rectangle_path(float(ts[i, j])), rtol=0, atol=0)


def test_rectangle_dtypes():
    assert rectangle_path(12.0).dtype == F64
    assert rectangle_path(torch.tensor([12.0], dtype=torch.float32)).dtype == torch.float32
    assert rectangle_path(torch.tensor([12, 30])).dtype == F64  # integer times -> float64
    assert rectangle_path(12.0, dtype=torch.float32).dtype == torch.float32
    torch.testing.assert_close(
        rectangle_path(torch.tensor(30.0, dtype=torch.float32)).double(),
        rectangle_path(30.0),
        rtol=0,
        atol=1e-6,
    )


def test_rectangle_custom_polygon_and_options():
    tri = [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (3.0, 4.0, 0.0)]  # perimeter 3 + 4 + 5 = 12
    assert polygon_perimeter(tri) == pytest.approx(12.0)
    # hold 0, speed 1: at t = 5 we are 2 m up the second edge; at t = 9.5 half-way back.
    torch.testing.assert_close(
        rectangle_path(5.0, tri, hold=0.0, speed=1.0), torch.tensor([3.0, 2.0, 0.0], dtype=F64)
    )
    torch.testing.assert_close(
        rectangle_path(9.5, tri, hold=0.0, speed=1.0), torch.tensor([1.5, 2.0, 0.0], dtype=F64)
    )
    # Half a lap stops at the half-way point and stays there.
    torch.testing.assert_close(
        rectangle_path(100.0, tri, hold=0.0, speed=1.0, laps=0.5),
        torch.tensor([3.0, 3.0, 0.0], dtype=F64),
    )
    # Zero laps: never leaves corners[0].
    torch.testing.assert_close(rectangle_path(30.0, laps=0), C0, rtol=0, atol=0)
    # A duplicated corner (zero-length edge) is harmless.
    dup = [S1_RECTANGLE_CORNERS[0], *S1_RECTANGLE_CORNERS[:2], *S1_RECTANGLE_CORNERS[2:]]
    ts = torch.linspace(0.0, 120.0, 241, dtype=F64)
    torch.testing.assert_close(rectangle_path(ts, dup), rectangle_path(ts), rtol=0, atol=1e-12)


def test_rectangle_errors():
    with pytest.raises(ValueError, match="speed"):
        rectangle_path(1.0, speed=0.0)
    with pytest.raises(ValueError, match="hold"):
        rectangle_path(1.0, hold=-1.0)
    with pytest.raises(ValueError, match="laps"):
        rectangle_path(1.0, laps=-1)
    with pytest.raises(ValueError, match="corners must have shape"):
        rectangle_path(1.0, corners=[(0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="corners must have shape"):
        rectangle_path(1.0, corners=[(0.0, 0.0), (1.0, 0.0)])
    with pytest.raises(ValueError, match="zero perimeter"):
        rectangle_path(1.0, corners=[(1.0, 1.0, 1.0), (1.0, 1.0, 1.0)])


# ----------------------------------------------------------------------------- moving objects


def _sphere_direct(t: float, t0: float = 10.0) -> tuple[float, float, float]:
    tau = t - t0
    r1 = 0.1 * math.cos(0.06 * math.pi * tau) + 0.5
    r2 = 0.2 * math.cos(0.01 * math.pi * tau)
    return (
        r1 * math.cos(0.01 * math.pi * tau),
        r1 * math.sin(0.01 * math.pi * tau),
        -0.1 + r2 * math.sin(0.05 * math.pi * tau),
    )


def _target_direct(t: float) -> tuple[float, float, float]:
    r3 = 0.2 * math.cos(0.06 * math.pi * t) + 0.5
    return (
        r3 * math.cos(0.01 * math.pi * t),
        r3 * math.sin(0.01 * math.pi * t),
        0.5 + 0.2 * math.cos(0.01 * t),
    )


def test_paper_sphere_center_hand_values():
    # tau = 0: R1 = 0.6, R2 = 0.2 -> (0.6, 0, -0.1).
    torch.testing.assert_close(
        paper_sphere_center(10.0), torch.tensor([0.6, 0.0, -0.1], dtype=F64), rtol=0, atol=1e-15
    )
    # tau = 10: R1 = 0.1 cos(0.6 pi) + 0.5, angle 0.1 pi, z = -0.1 + 0.2 cos(0.1 pi) sin(0.5 pi).
    r1 = 0.1 * math.cos(0.6 * math.pi) + 0.5
    expected = (
        r1 * math.cos(0.1 * math.pi),
        r1 * math.sin(0.1 * math.pi),
        -0.1 + 0.2 * math.cos(0.1 * math.pi),
    )
    torch.testing.assert_close(
        paper_sphere_center(20.0), torch.tensor(expected, dtype=F64), rtol=0, atol=1e-15
    )
    # The clock offset: t0 = 0 at t = 10 equals the default at t = 20.
    torch.testing.assert_close(paper_sphere_center(10.0, t0=0.0), paper_sphere_center(20.0))


def test_paper_sphere_center_vs_direct_math():
    ts = torch.linspace(-10.0, 250.0, 521, dtype=F64)
    got = paper_sphere_center(ts)
    assert got.shape == (521, 3)
    expected = torch.tensor([_sphere_direct(float(t)) for t in ts], dtype=F64)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-14)
    expected5 = torch.tensor([_sphere_direct(float(t), t0=5.0) for t in ts], dtype=F64)
    torch.testing.assert_close(paper_sphere_center(ts, t0=5.0), expected5, rtol=0, atol=1e-14)


def test_paper_target_hand_values_and_vs_direct_math():
    # t = 0: R3 = 0.7 -> (0.7, 0, 0.7).
    torch.testing.assert_close(
        paper_target(0.0), torch.tensor([0.7, 0.0, 0.7], dtype=F64), rtol=0, atol=1e-15
    )
    # z carries no pi (as printed): at t = 100, z = 0.5 + 0.2 cos(1), not 0.5 + 0.2 cos(pi).
    assert float(paper_target(100.0)[2]) == pytest.approx(0.5 + 0.2 * math.cos(1.0), abs=1e-15)
    ts = torch.linspace(0.0, 60.0, 241, dtype=F64)
    expected = torch.tensor([_target_direct(float(t)) for t in ts], dtype=F64)
    torch.testing.assert_close(paper_target(ts), expected, rtol=0, atol=1e-14)


def test_moving_objects_shapes_and_dtypes():
    ts = torch.linspace(0.0, 60.0, 12, dtype=torch.float32).reshape(3, 4)
    for fn in (paper_sphere_center, paper_target):
        out = fn(ts)
        assert out.shape == (3, 4, 3) and out.dtype == torch.float32
        assert fn(1.5).shape == (3,) and fn(1.5).dtype == F64
        assert fn(ts, dtype=F64).dtype == F64
        torch.testing.assert_close(out[1, 2].double(), fn(float(ts[1, 2])), rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------- obstacles


def test_obstacle_constants():
    assert CUBE_A.center == (0.30, -0.20, 0.20)
    assert CUBE_A.half_extents == pytest.approx((0.07, 0.07, 0.07))
    assert CUBE_C.center == (0.0, 0.0, 0.40)
    assert CUBE_C.half_extents == pytest.approx((0.1, 0.1, 0.1))
    assert PAPER_SPHERE_RADIUS == 0.1
    torch.testing.assert_close(
        CUBE_A.half_extents_tensor(), torch.full((3,), 0.07, dtype=F64), rtol=0, atol=1e-15
    )
    assert CUBE_C.center_tensor(torch.float32).dtype == torch.float32
    with pytest.raises(dataclasses.FrozenInstanceError):
        CUBE_A.side = 1.0  # type: ignore[misc]


def test_box_and_sphere_helpers():
    b = Box(center=[1, 2, 3], side=(0.2, 0.4, 0.6))
    assert b.center == (1.0, 2.0, 3.0)
    assert b.sides == pytest.approx((0.2, 0.4, 0.6))
    assert b.half_extents == pytest.approx((0.1, 0.2, 0.3))
    s = Sphere(center=(0.0, 0.5, 1.0), radius=0.25)
    torch.testing.assert_close(s.center_tensor(), torch.tensor([0.0, 0.5, 1.0], dtype=F64))
    with pytest.raises(ValueError, match="positive"):
        Box(center=(0, 0, 0), side=0.0)
    with pytest.raises(ValueError, match="positive"):
        Box(center=(0, 0, 0), side=(0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="3 finite numbers"):
        Box(center=(0, 0), side=0.1)
    with pytest.raises(ValueError, match="positive"):
        Sphere(center=(0, 0, 0), radius=-0.1)
