"""Tests of nnmpc.geometry: capsule–sphere / capsule–box signed surface distances (docs/model.md#frames, #nmpc)."""

from __future__ import annotations

import math

import pytest
import torch

from nnmpc.geometry import (
    capsule_box_distance,
    capsule_sphere_distance,
    link_obstacle_contacts,
    link_obstacle_distances,
    min_clearance,
    point_box_sdf,
    segment_box_sdf,
)

F64 = torch.float64


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _dense_points(segments: torch.Tensor, n: int) -> torch.Tensor:
    """(N, 2, 3) segments -> (N, n, 3) points at t = linspace(0, 1, n)."""
    t = torch.linspace(0.0, 1.0, n, dtype=segments.dtype)
    a, b = segments[:, 0], segments[:, 1]
    return a[:, None] + t[None, :, None] * (b - a)[:, None]


def _box_surface_points(center: torch.Tensor, half: torch.Tensor, n: int) -> torch.Tensor:
    """Grid of n × n points on each of the six faces of a box, (6 n², 3)."""
    g = torch.linspace(-1.0, 1.0, n, dtype=F64)
    u, v = torch.meshgrid(g, g, indexing="ij")
    u, v = u.reshape(-1), v.reshape(-1)
    faces = []
    for axis in range(3):
        o1, o2 = [i for i in range(3) if i != axis]
        for sign in (-1.0, 1.0):
            p = torch.empty(u.numel(), 3, dtype=F64)
            p[:, axis] = sign
            p[:, o1] = u
            p[:, o2] = v
            faces.append(p)
    return center + torch.cat(faces) * half


def _sphere_surface_points(center: torch.Tensor, radius: float, n: int) -> torch.Tensor:
    """Fibonacci lattice of n points on a sphere, (n, 3)."""
    i = torch.arange(n, dtype=F64) + 0.5
    phi = torch.acos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    unit = torch.stack(
        [torch.cos(theta) * torch.sin(phi), torch.sin(theta) * torch.sin(phi), torch.cos(phi)], -1
    )
    return center + radius * unit


def _ternary_reference(segments, centers, half, iters: int = 200) -> torch.Tensor:
    """Independent reference: ternary search of the convex f(t) = sdf(a + t (b − a))."""
    a, d = segments[:, 0], segments[:, 1] - segments[:, 0]

    def f(t):
        return point_box_sdf(a + t[:, None] * d, centers, half)

    lo = torch.zeros(a.shape[0], dtype=F64)
    hi = torch.ones(a.shape[0], dtype=F64)
    for _ in range(iters):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        left = f(m1) < f(m2)
        hi = torch.where(left, m2, hi)
        lo = torch.where(left, lo, m1)
    return torch.minimum(f(lo), torch.minimum(f(torch.zeros_like(lo)), f(torch.ones_like(lo))))


def _random_box_cases(n: int, seed: int):
    """Random segments and boxes; about a third penetrate, some lie fully inside."""
    g = _gen(seed)
    seg = (torch.rand(n, 2, 3, generator=g, dtype=F64) * 2 - 1) * 0.8
    centers = (torch.rand(n, 3, generator=g, dtype=F64) * 2 - 1) * 0.3
    half = torch.rand(n, 3, generator=g, dtype=F64) * 0.4 + 0.02
    # A few segments entirely inside their box, a few axis-parallel, one degenerate.
    k = n // 10
    seg[:k] = (
        centers[:k, None] + (torch.rand(k, 2, 3, generator=g, dtype=F64) - 0.5) * half[:k, None]
    )
    seg[k : 2 * k, 1, 1:] = seg[k : 2 * k, 0, 1:]
    seg[2 * k, 1] = seg[2 * k, 0]
    return seg, centers, half


# ----------------------------------------------------------------------------- point–box SDF


def test_point_box_sdf_hand_values():
    c = torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    h = torch.tensor([0.1, 0.2, 0.3], dtype=F64)
    pts = torch.tensor(
        [
            [1.5, 2.0, 3.0],  # face, x: 0.5 - 0.1
            [1.0, 2.0, 2.0],  # face, -z: 1.0 - 0.3
            [1.4, 2.6, 3.0],  # edge: hypot(0.3, 0.4)
            [1.4, 2.6, 4.5],  # corner: norm(0.3, 0.4, 1.2)
            [1.0, 2.0, 3.0],  # centre: -min(h)
            [1.05, 2.0, 3.1],  # inside: nearest face is x at 0.05
            [1.0, 2.15, 3.0],  # inside: nearest face is y at 0.05 (x is at 0.1)
            [1.1, 2.0, 3.0],  # on the surface
        ],
        dtype=F64,
    )
    expected = torch.tensor(
        [0.4, 0.7, 0.5, math.sqrt(0.09 + 0.16 + 1.44), -0.1, -0.05, -0.05, 0.0], dtype=F64
    )
    torch.testing.assert_close(point_box_sdf(pts, c, h), expected, rtol=0, atol=1e-12)


def test_point_box_sdf_matches_surface_sampling():
    g = _gen(1)
    c = torch.tensor([0.1, -0.2, 0.3], dtype=F64)
    h = torch.tensor([0.2, 0.1, 0.15], dtype=F64)
    pts = c + (torch.rand(300, 3, generator=g, dtype=F64) * 2 - 1) * 0.25
    n = 81
    surf = _box_surface_points(c, h, n)
    brute = torch.cdist(pts, surf).amin(-1)
    inside = ((pts - c).abs() <= h).all(-1)
    brute = torch.where(inside, -brute, brute)
    assert 20 < int(inside.sum()) < 280
    tol = float(2 * h.max()) / (n - 1) * math.sqrt(2) / 2 + 1e-12  # half the grid diagonal
    exact = point_box_sdf(pts, c, h)
    assert torch.equal(exact < 0, inside)
    # Surface samples are never closer than the nearest surface point: |brute| >= |exact|.
    assert torch.all(brute.abs() >= exact.abs() - 1e-12)
    assert torch.all(brute.abs() - exact.abs() <= tol)


# ----------------------------------------------------------------------------- capsule–sphere


def test_capsule_sphere_hand_values():
    seg = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=F64).expand(5, 2, 3)
    centers = torch.tensor(
        [
            [0.5, 0.3, 0.0],  # beside the middle: 0.3 - 0.13
            [2.0, 0.0, 0.0],  # beyond the end b: 1.0 - 0.13
            [-0.3, 0.0, 0.4],  # beyond the end a: 0.5 - 0.13
            [0.5, 0.05, 0.0],  # penetrating: 0.05 - 0.13
            [0.25, 0.0, 0.0],  # on the axis: -0.13
        ],
        dtype=F64,
    )
    d = capsule_sphere_distance(seg, 0.03, centers, 0.1)
    expected = torch.tensor([0.17, 0.87, 0.37, -0.08, -0.13], dtype=F64)
    torch.testing.assert_close(d, expected, rtol=0, atol=1e-12)


def test_capsule_sphere_degenerate_segment_is_point_distance():
    p = torch.tensor([0.2, 0.1, -0.3], dtype=F64)
    seg = torch.stack([p, p])
    c = torch.tensor([1.0, 1.0, 1.0], dtype=F64)
    d = capsule_sphere_distance(seg, 0.03, c, 0.2)
    assert d.item() == pytest.approx(float(torch.linalg.vector_norm(p - c)) - 0.23, abs=1e-12)


def test_capsule_sphere_vs_dense_sampling():
    g = _gen(2)
    n = 200
    seg = torch.rand(n, 2, 3, generator=g, dtype=F64) * 2 - 1
    centers = torch.rand(n, 3, generator=g, dtype=F64) * 2 - 1
    radii = torch.rand(n, generator=g, dtype=F64) * 0.4
    r_cap = 0.03
    # Force penetration for a quarter of the cases: centre near a point of the segment.
    k = n // 4
    t = torch.rand(k, 1, generator=g, dtype=F64)
    centers[:k] = seg[:k, 0] + t * (seg[:k, 1] - seg[:k, 0]) + 0.02
    exact = capsule_sphere_distance(seg, r_cap, centers, radii)
    m = 20001
    pts = _dense_points(seg, m)
    brute = torch.linalg.vector_norm(pts - centers[:, None], dim=-1).amin(-1) - r_cap - radii
    length = torch.linalg.vector_norm(seg[:, 1] - seg[:, 0], dim=-1)
    assert int((exact < 0).sum()) >= k
    assert torch.all(exact <= brute + 1e-12)
    assert torch.all(brute - exact <= length * 0.5 / (m - 1) + 1e-12)


def test_capsule_sphere_vs_surface_sampling_outside():
    g = _gen(3)
    for _ in range(10):
        seg = torch.rand(2, 3, generator=g, dtype=F64) * 2 - 1
        c = torch.rand(3, generator=g, dtype=F64) * 3 - 1.5
        radius = 0.15
        exact = capsule_sphere_distance(seg, 0.0, c, radius)
        if exact <= 0:
            continue
        surf = _sphere_surface_points(c, radius, 4000)
        pts = _dense_points(seg[None], 2001)[0]
        brute = torch.cdist(pts, surf).min()
        assert float(exact) <= float(brute) + 1e-12
        assert float(brute - exact) < 0.01  # lattice spacing ~ r sqrt(4 pi / n) = 0.0084


# ----------------------------------------------------------------------------- capsule–box


def test_capsule_box_hand_values():
    c = torch.zeros(3, dtype=F64)
    h = torch.tensor([0.1, 0.2, 0.3], dtype=F64)
    seg = torch.tensor(
        [
            [[0.5, -1.0, 0.0], [0.5, 1.0, 0.0]],  # parallel to the +x face: 0.4
            [[0.5, 0.5, -1.0], [0.5, 0.5, 1.0]],  # parallel to the (+x, +y) edge: hypot(.4, .3)
            [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]],  # pointing away from the corner: norm(.9,.8,.7)
            [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],  # through the centre along x: -min h = -0.1
            [[0.0, -1.0, 0.01], [0.0, 1.0, 0.01]],  # along y, off-centre in z: -0.1 (x face)
            [[0.05, 0.0, 0.0], [0.05, 0.0, 2.0]],  # exits through the top: -0.05 at the start
            [[0.0, 0.0, 0.6], [0.0, 0.0, 0.3]],  # touches the top face at its end: 0
        ],
        dtype=F64,
    )
    expected = torch.tensor(
        [0.4, 0.5, math.sqrt(0.81 + 0.64 + 0.49), -0.1, -0.1, -0.05, 0.0], dtype=F64
    )
    d = capsule_box_distance(seg, 0.03, c, h)
    torch.testing.assert_close(d, expected - 0.03, rtol=0, atol=1e-12)


def test_capsule_box_vs_dense_sampling_and_reference():
    seg, centers, half = _random_box_cases(300, seed=4)
    exact = segment_box_sdf(seg, centers, half)
    m = 10001
    brute = point_box_sdf(_dense_points(seg, m), centers[:, None], half[:, None]).amin(-1)
    length = torch.linalg.vector_norm(seg[:, 1] - seg[:, 0], dim=-1)
    n_pen = int((exact < 0).sum())
    assert 60 < n_pen < 240, n_pen
    # Each sample is a true value of the convex f, so the minimum can be no larger; the samples
    # are dense enough that it is not much smaller (f is 1-Lipschitz in the point).
    assert torch.all(exact <= brute + 1e-12)
    assert torch.all(brute - exact <= length * 0.5 / (m - 1) + 1e-12)
    # Accuracy against an independent 200-iteration ternary search: far below 1e-6 m.
    ref = _ternary_reference(seg, centers, half)
    assert float((exact - ref).abs().max()) < 1e-10
    # The capsule radius just shifts the value.
    torch.testing.assert_close(
        capsule_box_distance(seg, 0.03, centers, half), exact - 0.03, rtol=0, atol=1e-15
    )


def test_capsule_box_vs_surface_sampling():
    seg, centers, half = _random_box_cases(40, seed=5)
    exact = segment_box_sdf(seg, centers, half)
    n = 41
    for i in range(seg.shape[0]):
        surf = _box_surface_points(centers[i], half[i], n)
        pts = _dense_points(seg[i : i + 1], 401)[0]
        dist = torch.cdist(pts, surf).amin(-1)
        inside = ((pts - centers[i]).abs() <= half[i]).all(-1)
        brute = torch.where(inside, -dist, dist).min()
        spacing = float(2 * half[i].max()) / (n - 1) * math.sqrt(2) / 2
        seg_len = float(torch.linalg.vector_norm(seg[i, 1] - seg[i, 0]))
        # Outside samples over-estimate, inside samples under-estimate the signed distance.
        assert abs(float(brute - exact[i])) <= spacing + seg_len * 0.5 / 400 + 1e-12


def test_capsule_box_degenerate_segment_is_point_sdf():
    g = _gen(6)
    p = torch.rand(20, 3, generator=g, dtype=F64) - 0.5
    c = torch.zeros(3, dtype=F64)
    h = torch.tensor([0.2, 0.1, 0.3], dtype=F64)
    seg = torch.stack([p, p], dim=-2)
    torch.testing.assert_close(
        segment_box_sdf(seg, c, h), point_box_sdf(p, c, h), rtol=0, atol=1e-15
    )


def test_float32_close_to_float64():
    seg, centers, half = _random_box_cases(200, seed=7)
    d64 = capsule_box_distance(seg, 0.03, centers, half)
    d32 = capsule_box_distance(seg.float(), 0.03, centers.float(), half.float())
    assert d32.dtype == torch.float32
    torch.testing.assert_close(d32.double(), d64, rtol=0, atol=2e-6)
    s64 = capsule_sphere_distance(seg, 0.03, centers, 0.1)
    s32 = capsule_sphere_distance(seg.float(), 0.03, centers.float(), 0.1)
    torch.testing.assert_close(s32.double(), s64, rtol=0, atol=2e-6)


# ----------------------------------------------------------------------------- gradients


def test_gradcheck_capsule_sphere():
    g = _gen(8)
    seg = (torch.rand(6, 2, 3, generator=g, dtype=F64) * 2 - 1).requires_grad_()
    centers = (torch.rand(6, 3, generator=g, dtype=F64) * 2 - 1).requires_grad_()
    radii = (torch.rand(6, generator=g, dtype=F64) * 0.2 + 0.05).requires_grad_()
    r_cap = torch.tensor(0.03, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(capsule_sphere_distance, (seg, r_cap, centers, radii))


def test_gradcheck_capsule_box_apart():
    g = _gen(9)
    seg = torch.rand(8, 2, 3, generator=g, dtype=F64) * 2 - 1
    centers = (torch.rand(8, 3, generator=g, dtype=F64) * 2 - 1) * 0.2
    half = torch.rand(8, 3, generator=g, dtype=F64) * 0.1 + 0.05
    assert torch.all(segment_box_sdf(seg, centers, half) > 0.01)
    r_cap = torch.tensor(0.03, dtype=F64, requires_grad=True)
    args = (seg.requires_grad_(), r_cap, centers.requires_grad_(), half.requires_grad_())
    assert torch.autograd.gradcheck(capsule_box_distance, args)


def test_gradcheck_capsule_box_penetrating():
    h = torch.tensor([0.3, 0.25, 0.35], dtype=F64)
    seg = torch.tensor(
        [
            [[-1.0, -0.9, 0.05], [1.0, 1.1, -0.02]],  # crosses; optimum at a vertex of two faces
            [[0.02, 0.01, -1.0], [0.05, -0.03, 1.0]],  # crosses near the z axis: x face deepest
            [[0.05, 0.03, 0.1], [0.8, 0.9, 0.7]],  # starts inside: optimum at the end point a
            [[-0.1, 0.05, -0.08], [0.12, -0.04, 0.1]],  # wholly inside
        ],
        dtype=F64,
    )
    centers = torch.tensor([0.01, -0.02, 0.03], dtype=F64).expand(4, 3).clone()
    assert torch.all(segment_box_sdf(seg, centers, h) < -0.05)
    r_cap = torch.tensor(0.03, dtype=F64, requires_grad=True)
    args = (seg.requires_grad_(), r_cap, centers.requires_grad_(), h.requires_grad_())
    assert torch.autograd.gradcheck(capsule_box_distance, args)


def test_gradient_finite_at_zero_axis_distance():
    seg = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=F64, requires_grad=True)
    c = torch.tensor([0.5, 0.0, 0.0], dtype=F64, requires_grad=True)
    capsule_sphere_distance(seg, 0.03, c, 0.1).backward()
    assert torch.isfinite(seg.grad).all() and torch.isfinite(c.grad).all()
    box_seg = seg.detach().clone().requires_grad_()
    capsule_box_distance(box_seg, 0.03, c, torch.zeros(3, dtype=F64)).backward()
    assert torch.isfinite(box_seg.grad).all()


# ----------------------------------------------------------------------------- batching, shapes


def test_pair_functions_broadcast_and_match_loop():
    seg, centers, half = _random_box_cases(4, seed=10)
    g = _gen(11)
    c5 = torch.rand(5, 3, generator=g, dtype=F64) - 0.5
    h5 = torch.rand(5, 3, generator=g, dtype=F64) * 0.3 + 0.01
    r5 = torch.rand(5, generator=g, dtype=F64) * 0.2
    box = capsule_box_distance(seg[:, None], 0.03, c5[None], h5[None])
    sph = capsule_sphere_distance(seg[:, None], 0.03, c5[None], r5[None])
    assert box.shape == (4, 5) and sph.shape == (4, 5)
    for i in range(4):
        for j in range(5):
            ref_box = capsule_box_distance(seg[i], 0.03, c5[j], h5[j])
            ref_sph = capsule_sphere_distance(seg[i], 0.03, c5[j], r5[j])
            assert float(box[i, j]) == pytest.approx(float(ref_box), abs=1e-14)
            assert float(sph[i, j]) == pytest.approx(float(ref_sph), abs=1e-14)
    # Shared half extents (3,) and a per-capsule radius tensor broadcast too.
    rc = torch.tensor([0.0, 0.01, 0.02, 0.03], dtype=F64)[:, None]
    torch.testing.assert_close(
        capsule_box_distance(seg[:, None], rc, c5[None], h5[0]),
        capsule_box_distance(seg[:, None], 0.0, c5[None], h5[0].expand(5, 3)[None]) - rc,
    )


def _scene(batch: int, seed: int, n_links: int = 4, n_sph: int = 2, n_box: int = 3):
    g = _gen(seed)
    seg = (torch.rand(batch, n_links, 2, 3, generator=g, dtype=F64) * 2 - 1) * 0.6
    sc = (torch.rand(batch, n_sph, 3, generator=g, dtype=F64) * 2 - 1) * 0.5
    sr = torch.rand(n_sph, generator=g, dtype=F64) * 0.2 + 0.05
    bc = (torch.rand(batch, n_box, 3, generator=g, dtype=F64) * 2 - 1) * 0.5
    bh = torch.rand(n_box, 3, generator=g, dtype=F64) * 0.15 + 0.02
    return seg, sc, sr, bc, bh


def test_link_obstacle_distances_matches_loop():
    seg, sc, sr, bc, bh = _scene(6, seed=12)
    d = link_obstacle_distances(seg, 0.03, sc, sr, bc, bh)
    assert d.shape == (6, 4, 5)
    assert bool((d < 0).any()) and bool((d > 0).any())
    for b in range(6):
        for link in range(4):
            for s in range(2):
                ref = capsule_sphere_distance(seg[b, link], 0.03, sc[b, s], sr[s])
                assert float(d[b, link, s]) == pytest.approx(float(ref), abs=1e-14)
            for k in range(3):
                ref = capsule_box_distance(seg[b, link], 0.03, bc[b, k], bh[k])
                assert float(d[b, link, 2 + k]) == pytest.approx(float(ref), abs=1e-14)
    # min_clearance is the min over links and obstacles.
    mc = min_clearance(d)
    assert mc.shape == (6,)
    torch.testing.assert_close(mc, d.reshape(6, -1).min(-1).values)


def test_link_obstacle_distances_per_batch_obstacle_sizes_and_radius():
    seg, sc, sr, bc, bh = _scene(3, seed=13)
    ref = link_obstacle_distances(seg, 0.03, sc, sr, bc, bh)
    got = link_obstacle_distances(seg, 0.03, sc, sr.expand(3, -1), bc, bh.expand(3, -1, -1))
    torch.testing.assert_close(got, ref, rtol=0, atol=0)
    r_link = torch.tensor([0.01, 0.02, 0.03, 0.04], dtype=F64)
    got = link_obstacle_distances(seg, r_link, sc, sr, bc, bh)
    torch.testing.assert_close(got, ref + 0.03 - r_link[None, :, None], rtol=0, atol=1e-15)
    # Obstacles with batch dimension 1 broadcast over B.
    got = link_obstacle_distances(seg, 0.03, sc[:1], sr, bc[:1], bh)
    ref0 = link_obstacle_distances(
        seg, 0.03, sc[:1].expand(3, -1, -1), sr, bc[:1].expand(3, -1, -1), bh
    )
    torch.testing.assert_close(got, ref0, rtol=0, atol=0)


def test_link_obstacle_distances_flattened_horizon_batch():
    b, horizon = 3, 5
    seg, sc, sr, bc, bh = _scene(b * horizon, seed=14)
    flat = link_obstacle_distances(seg, 0.03, sc, sr, bc, bh)
    per_step = torch.stack(
        [
            link_obstacle_distances(
                seg.view(b, horizon, 4, 2, 3)[:, j],
                0.03,
                sc.view(b, horizon, 2, 3)[:, j],
                sr,
                bc.view(b, horizon, 3, 3)[:, j],
                bh,
            )
            for j in range(horizon)
        ],
        dim=1,
    )
    torch.testing.assert_close(flat.view(b, horizon, 4, 5), per_step, rtol=0, atol=0)


def test_link_obstacle_distances_subsets_and_empty():
    seg, sc, sr, bc, bh = _scene(2, seed=15)
    both = link_obstacle_distances(seg, 0.03, sc, sr, bc, bh)
    only_s = link_obstacle_distances(seg, 0.03, sphere_centers=sc, sphere_radii=sr)
    only_b = link_obstacle_distances(seg, 0.03, box_centers=bc, box_half_extents=bh)
    torch.testing.assert_close(only_s, both[..., :2], rtol=0, atol=0)
    torch.testing.assert_close(only_b, both[..., 2:], rtol=0, atol=0)
    none = link_obstacle_distances(seg, 0.03)
    assert none.shape == (2, 4, 0)
    mc = min_clearance(none)
    assert mc.shape == (2,) and torch.isinf(mc).all() and bool((mc > 0).all())
    no_links = link_obstacle_distances(seg[:, :0], 0.03, sc, sr, bc, bh)
    assert no_links.shape == (2, 0, 5)
    assert torch.isinf(min_clearance(no_links)).all()


def test_link_obstacle_distances_gradient_flows_to_segments():
    seg, sc, sr, bc, bh = _scene(4, seed=16)
    seg.requires_grad_()
    min_clearance(link_obstacle_distances(seg, 0.03, sc, sr, bc, bh)).sum().backward()
    assert torch.isfinite(seg.grad).all()
    assert float(seg.grad.abs().sum()) > 0


# ----------------------------------------------------------------------------- errors


def test_bad_shapes_raise():
    seg = torch.zeros(4, 2, 3, dtype=F64)
    c = torch.zeros(4, 3, dtype=F64)
    h = torch.full((4, 3), 0.1, dtype=F64)
    with pytest.raises(ValueError, match=r"segments must have shape \(\.\.\., 2, 3\)"):
        capsule_sphere_distance(torch.zeros(4, 3, 3, dtype=F64), 0.03, c, 0.1)
    with pytest.raises(ValueError, match="segments must have shape"):
        capsule_box_distance(torch.zeros(4, 2, 2, dtype=F64), 0.03, c, h)
    with pytest.raises(ValueError, match="centers must have shape"):
        capsule_sphere_distance(seg, 0.03, torch.zeros(4, 2, dtype=F64), 0.1)
    with pytest.raises(ValueError, match="half_extents must have shape"):
        capsule_box_distance(seg, 0.03, c, torch.zeros(4, dtype=F64))
    with pytest.raises(TypeError, match="floating-point"):
        capsule_sphere_distance(torch.zeros(4, 2, 3, dtype=torch.long), 0.03, c, 0.1)
    with pytest.raises(ValueError, match=r"\(B, L, 2, 3\)"):
        link_obstacle_distances(seg, 0.03)
    segs = torch.zeros(2, 4, 2, 3, dtype=F64)
    with pytest.raises(ValueError, match="sphere_radii must have shape"):
        link_obstacle_distances(segs, 0.03, torch.zeros(2, 3, 3, dtype=F64), torch.ones(2))
    with pytest.raises(ValueError, match="sphere_radii is required"):
        link_obstacle_distances(segs, 0.03, torch.zeros(2, 3, 3, dtype=F64))
    with pytest.raises(ValueError, match="sphere_centers must have shape"):
        link_obstacle_distances(segs, 0.03, torch.zeros(3, 1, 3, dtype=F64), torch.ones(1))
    with pytest.raises(ValueError, match="box_half_extents must have shape"):
        link_obstacle_distances(
            segs, 0.03, box_centers=torch.zeros(2, 2, 3), box_half_extents=torch.ones(3, 3)
        )
    with pytest.raises(ValueError, match="box_half_extents is required"):
        link_obstacle_distances(segs, 0.03, box_centers=torch.zeros(2, 2, 3))
    with pytest.raises(ValueError, match="without box_centers"):
        link_obstacle_distances(segs, 0.03, box_half_extents=torch.ones(2, 3))
    with pytest.raises(ValueError, match=r"\(B, L, M\)"):
        min_clearance(torch.zeros(3, 4))


def test_negative_sizes_raise():
    seg = torch.zeros(4, 2, 3, dtype=F64)
    c = torch.zeros(4, 3, dtype=F64)
    h = torch.full((4, 3), 0.1, dtype=F64)
    with pytest.raises(ValueError, match="radii must be non-negative"):
        capsule_sphere_distance(seg, 0.03, c, torch.tensor([0.1, -0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="capsule_radius must be non-negative"):
        capsule_sphere_distance(seg, -0.03, c, 0.1)
    with pytest.raises(ValueError, match="capsule_radius must be non-negative"):
        capsule_box_distance(seg, torch.tensor(-0.01), c, h)
    with pytest.raises(ValueError, match="half_extents must be non-negative"):
        capsule_box_distance(seg, 0.03, c, -h)


# ----------------------------------------------------------------------------- closest points, normals
def _contact_gradients_match(seg, r, sc, sr, bc, bh):
    """link_obstacle_contacts' (1 − t)·n and t·n are the autograd gradients of every distance
    in the capsule end points (the envelope theorem), and its distances are the distances."""
    seg = seg.clone().requires_grad_(True)
    d = link_obstacle_distances(seg, r, sc, sr, bc, bh)
    c = link_obstacle_contacts(seg.detach(), r, sc, sr, bc, bh)
    torch.testing.assert_close(c.distances, d.detach(), atol=1e-14, rtol=0)
    for link in range(d.shape[1]):
        for m in range(d.shape[2]):
            (grad,) = torch.autograd.grad(d[:, link, m].sum(), seg, retain_graph=True)
            t, n = c.t[:, link, m, None], c.normals[:, link, m]
            torch.testing.assert_close(grad[:, link, 0], (1 - t) * n, atol=1e-12, rtol=0)
            torch.testing.assert_close(grad[:, link, 1], t * n, atol=1e-12, rtol=0)
    return c


def test_contacts_give_the_distance_gradients_apart_and_penetrating():
    seg, sc, sr, bc, bh = _scene(64, seed=21)
    bh[0] = 0.12  # a cube: crossings of different face pairs coincide on its diagonals
    c = _contact_gradients_match(seg, torch.tensor([0.03, 0.02, 0.04, 0.03], dtype=F64), sc, sr, bc, bh)
    assert bool((c.distances < 0).any()) and bool((c.distances > 0).any())
    assert bool(((c.t > 0) & (c.t < 1)).any()) and bool((c.t == 0).any())
    # the hand-made penetrating cases of the box gradcheck: vertex, face, end point, inside
    h = torch.tensor([[0.3, 0.25, 0.35]], dtype=F64)
    pen = torch.tensor([[[-1.0, -0.9, 0.05], [1.0, 1.1, -0.02]], [[0.02, 0.01, -1.0], [0.05, -0.03, 1.0]],
                        [[0.05, 0.03, 0.1], [0.8, 0.9, 0.7]], [[-0.1, 0.05, -0.08], [0.12, -0.04, 0.1]]],
                       dtype=F64)[:, None]
    box = torch.tensor([0.01, -0.02, 0.03], dtype=F64).expand(4, 1, 3)
    c = _contact_gradients_match(pen, 0.03, None, None, box, h)
    assert bool((c.distances < -0.05).all())


def test_contacts_without_obstacles_and_shapes():
    seg, sc, sr, bc, bh = _scene(3, seed=22)
    c = link_obstacle_contacts(seg, 0.03)
    assert c.distances.shape == (3, 4, 0) and c.normals.shape == (3, 4, 0, 3)
    c = link_obstacle_contacts(seg, 0.03, sc, sr, bc, bh)
    assert c.distances.shape == c.t.shape == (3, 4, 5) and c.normals.shape == (3, 4, 5, 3)
    # outside every obstacle the normals are unit vectors
    apart = c.distances > 1e-6
    torch.testing.assert_close(c.normals.norm(dim=-1)[apart], torch.ones(int(apart.sum()), dtype=F64))
    with pytest.raises(ValueError, match="sphere_radii"):
        link_obstacle_contacts(seg, 0.03, sc, None)
