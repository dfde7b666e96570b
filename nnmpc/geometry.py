"""Batched, differentiable surface distances between link capsules and obstacles.

Every link is a capsule: the segment between its joint origins, swept by a ball of radius
``capsule_radius`` (docs/model.md#frames, r_link = 0.03 m by default). Obstacles are spheres (centre, radius)
and axis-aligned boxes (centre, half extents); cubes are boxes (docs/model.md#scenarios). The NMPC cost [4]
and the clearance constraint of docs/model.md#nmpc use the smallest of these distances, D_O.

All distances are *signed surface distances* in metres: positive when the capsule and the
obstacle are apart (then it is their exact Euclidean gap), negative when they overlap.

- capsule–sphere: ``min_t ‖a + t (b − a) − c‖ − r_capsule − r_sphere``, t ∈ [0, 1] (exact, the
  penetration depth along the closest axis point when negative);
- capsule–box: ``min_t sdf_box(a + t (b − a)) − r_capsule`` with ``sdf_box`` the exact signed
  distance function of the box (negative inside: minus the distance to the nearest face).

The box case is solved exactly (no iterative search). Along the segment the point-to-box signed
distance f(t) is convex. If the segment misses the box, f(t)² equals
F(t) = Σ_i relu(|x_i(t)| − h_i)², a convex, C¹, piecewise-quadratic function whose derivative is
piecewise linear with breakpoints where the segment crosses the six face planes: the root of F'
is found exactly by sorting those breakpoints and interpolating linearly on the bracketing piece.
If the segment meets the box, min f = min_t max_i (|x_i(t)| − h_i), the minimum of the upper
envelope of six lines in t, attained at an end point or at an intersection of two of the lines
(17 candidates). The minimiser is located under ``no_grad``; the returned value is then
re-evaluated differentiably at it (envelope theorem; for the penetrating case the intersection
parameter is itself recomputed differentiably, so the gradient of a vertex optimum is exact).

Shapes are batch-first; ``...`` denotes arbitrary broadcastable leading dimensions.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import torch

__all__ = [
    "LinkContacts",
    "capsule_box_distance",
    "capsule_sphere_distance",
    "link_obstacle_contacts",
    "link_obstacle_distances",
    "min_clearance",
    "point_box_sdf",
    "segment_box_sdf",
]

# Pairs (i, j), i < j, of the six lines l_k(t) = s_k t + b_k of the penetrating box case.
_PAIRS_I, _PAIRS_J = (list(p) for p in zip(*itertools.combinations(range(6), 2), strict=True))
_CONSTANTS: dict[tuple[str, torch.dtype, torch.device], torch.Tensor] = {}


def _constant(name: str, like: torch.Tensor) -> torch.Tensor:
    """Small constant tensors in ``like``'s dtype and device, made once: ``ends`` (2,) the end
    points t = 0, 1 of a segment; ``pair_diff`` (6, 15), column p = e_i − e_j for line pair p;
    ``line_grads`` (6, 3), the gradients of the lines ±x_i − h_i."""
    key = (name, like.dtype, like.device)
    compiling = torch.compiler.is_compiling()  # traced: a graph constant (a cache would be a guard)
    if compiling or key not in _CONSTANTS:
        if name == "ends":
            value = torch.tensor([0.0, 1.0])
        elif name == "pair_diff":
            value = torch.zeros(6, 15)
            value[_PAIRS_I, range(15)] = 1.0
            value[_PAIRS_J, range(15)] = -1.0
        else:
            value = torch.cat([torch.eye(3), -torch.eye(3)])
        value = value.to(dtype=like.dtype, device=like.device)
        if compiling:
            return value
        _CONSTANTS[key] = value
    return _CONSTANTS[key]


def _check_segments(segments: torch.Tensor) -> None:
    if not isinstance(segments, torch.Tensor):
        raise TypeError(f"segments must be a torch.Tensor, got {type(segments).__name__}")
    if segments.dim() < 2 or segments.shape[-2:] != (2, 3):
        raise ValueError(
            "segments must have shape (..., 2, 3) (two 3-D end points), "
            f"got {tuple(segments.shape)}"
        )
    if not segments.is_floating_point():
        raise TypeError(f"segments must be a floating-point tensor, got {segments.dtype}")


def _check_points(name: str, x: torch.Tensor) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 1 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {tuple(x.shape)}")


def _as_nonnegative(
    name: str, value: float | torch.Tensor, like: torch.Tensor
) -> torch.Tensor | float:
    """Validate a radius-like quantity (float or tensor) and check it is ≥ 0."""
    if isinstance(value, torch.Tensor):
        if not torch.compiler.is_compiling() and value.numel() > 0 and bool((value < 0).any()):
            raise ValueError(f"{name} must be non-negative, got min {float(value.min()):.6g}")
        return value.to(dtype=like.dtype, device=like.device)
    value = float(value)
    if value < 0:
        raise ValueError(f"{name} must be non-negative, got {value}")
    return value


def _as_tensor_like(name: str, value: float | torch.Tensor, like: torch.Tensor) -> torch.Tensor | float:
    """A radius-like quantity in ``like``'s dtype and device, unchecked."""
    return value.to(dtype=like.dtype, device=like.device) if isinstance(value, torch.Tensor) else float(value)


def point_box_sdf(
    points: torch.Tensor, centers: torch.Tensor, half_extents: torch.Tensor
) -> torch.Tensor:
    """Exact signed distance (m) from points to axis-aligned boxes.

    With q = |p − c| − h: sdf = ‖max(q, 0)‖ + min(max_i q_i, 0) (positive outside: Euclidean
    distance to the box; negative inside: minus the distance to the nearest face).

    Args:
        points: (..., 3) m.
        centers: (..., 3) m, box centres.
        half_extents: (..., 3) m, non-negative half side lengths.

    Returns:
        (...) signed distances, broadcast over the leading dimensions.
    """
    return _box_frame_sdf(points - centers, half_extents)


def _box_frame_sdf(x: torch.Tensor, half_extents: torch.Tensor) -> torch.Tensor:
    """Signed distance of points x (..., 3), given relative to the box centre, to the box."""
    q = x.abs() - half_extents
    outside = torch.linalg.vector_norm(q.clamp_min(0.0), dim=-1)
    inside = q.amax(dim=-1).clamp_max(0.0)
    return outside + inside


def capsule_sphere_distance(
    segments: torch.Tensor,
    capsule_radius: float | torch.Tensor,
    centers: torch.Tensor,
    radii: float | torch.Tensor,
) -> torch.Tensor:
    """Signed surface distance between capsules and spheres (docs/model.md#frames, #nmpc: D_O).

    d = min_{t∈[0,1]} ‖a + t (b − a) − c‖ − r_capsule − r_sphere, negative when overlapping.
    The closest segment parameter is the clamped projection t = clip((c − a)·(b − a)/‖b − a‖²);
    it is computed without gradient and the distance re-evaluated differentiably at it (the
    derivative of the distance in t vanishes at an interior optimum, so gradients are exact).

    Args:
        segments: (..., 2, 3) m, capsule axis end points a = segments[..., 0, :], b = [..., 1, :].
        capsule_radius: float or tensor broadcastable to (...), m, ≥ 0.
        centers: (..., 3) m, sphere centres.
        radii: float or tensor broadcastable to (...), m, ≥ 0.

    Returns:
        (...) signed distances in m, broadcast over all leading dimensions.
    """
    _check_segments(segments)
    _check_points("centers", centers)
    capsule_radius = _as_nonnegative("capsule_radius", capsule_radius, segments)
    radii = _as_nonnegative("radii", radii, segments)
    a = segments[..., 0, :]
    d = segments[..., 1, :] - a
    with torch.no_grad():
        dd = d.detach()
        w = centers.detach() - a.detach()
        len2 = (dd * dd).sum(-1).clamp_min(torch.finfo(dd.dtype).tiny)
        t = ((w * dd).sum(-1) / len2).clamp(0.0, 1.0)
    closest = a + t.unsqueeze(-1) * d
    return torch.linalg.vector_norm(closest - centers, dim=-1) - capsule_radius - radii


def _line_envelope_min(
    u: torch.Tensor, d: torch.Tensor, h: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """min over t ∈ [0, 1] of max_i (|u_i + t d_i| − h_i), structure-of-arrays (no gradient).

    The function is the upper envelope of the six lines l_k(t) = s_k t + b_k, (s, b) =
    (±d_i, ±u_i − h_i); its minimum lies at t = 0, t = 1 or where two lines cross.

    Args:
        u, d, h: (3, M) box-frame start point, direction, half extents.

    Returns:
        value (M,), minimiser t (M,), index (M,) of the minimising candidate: 0 and 1 are the
        end points, 2 + p the crossing of line pair p = (_PAIRS_I[p], _PAIRS_J[p]).
    """
    s = torch.cat([d, -d], dim=0)  # (6, M)
    b = torch.cat([u - h, -u - h], dim=0)
    pi = torch.as_tensor(_PAIRS_I, device=u.device)
    pj = torch.as_tensor(_PAIRS_J, device=u.device)
    ds = s.index_select(0, pi) - s.index_select(0, pj)  # (15, M)
    ok = ds != 0
    t_pair = torch.where(
        ok, (b.index_select(0, pj) - b.index_select(0, pi)) / ds.where(ok, 1.0), 0.0
    )
    cand = torch.cat(
        [u.new_zeros(1, u.shape[1]), u.new_ones(1, u.shape[1]), t_pair.clamp(0.0, 1.0)]
    )
    env = s[0] * cand + b[0]  # (17, M)
    for k in range(1, 6):
        env = torch.maximum(env, s[k] * cand + b[k])
    value, idx = env.min(dim=0)
    return value, cand.gather(0, idx.unsqueeze(0)).squeeze(0), idx


def _segment_box_minimiser(
    u: torch.Tensor, d: torch.Tensor, h: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Locate the minimiser of f(t) = sdf_box(u + t d), t ∈ [0, 1] (no gradient).

    Structure-of-arrays inputs in the box frame: u (3, N) segment start minus box centre, d (3, N)
    direction b − a, h (3, N) half extents.

    Returns:
        t (N,) minimiser; ``pair`` (N,) long, the index into the 15 line pairs whose crossing is
        the minimiser in the penetrating case, −1 otherwise.
    """
    n = u.shape[1]
    # Segment misses the box: root of F'(t)/2 = Σ_i (x_i − clip(x_i, −h_i, h_i)) d_i, which is
    # continuous, non-decreasing and linear between the knots where x_i(t) = ±h_i.
    nonzero = d != 0
    d_safe = d.where(nonzero, 1.0)
    cross = torch.cat(
        [((h - u) / d_safe).where(nonzero, 0.0), ((-h - u) / d_safe).where(nonzero, 0.0)]
    )
    knots = torch.cat([u.new_zeros(1, n), u.new_ones(1, n), cross.clamp(0.0, 1.0)])  # (8, N)

    hb, db, ub = h.unsqueeze(1), d.unsqueeze(1), u.unsqueeze(1)

    def half_slope(t: torch.Tensor) -> torch.Tensor:  # t (K, N) -> F'(t)/2 (K, N)
        x = ub + t.unsqueeze(0) * db  # (3, K, N)
        return ((x - torch.clamp(x, -hb, hb)) * db).sum(0)

    neg = half_slope(knots) < 0  # (8, N); F' is monotone, so negatives precede non-negatives
    t_lo = knots.where(neg, 0.0).amax(dim=0)
    t_hi = knots.where(~neg, 1.0).amin(dim=0)
    g_lo, g_hi = half_slope(torch.stack([t_lo, t_hi]))
    denom = g_hi - g_lo
    pos = denom > 0
    frac = (-g_lo / denom.where(pos, 1.0)).where(pos, 0.0).clamp(0.0, 1.0)
    t = t_lo + frac * (t_hi - t_lo)
    pair = torch.full_like(t, -1, dtype=torch.long)

    # Does the segment meet the box? Its squared distance to the box at t is then 0 up to rounding.
    x = u + t * d
    gap2 = ((x - torch.clamp(x, -h, h)) ** 2).sum(0)
    scale = u.abs().amax(0) + d.abs().amax(0) + h.amax(0)
    tol = 64.0 * torch.finfo(u.dtype).eps * scale
    # Dense (no data-dependent shapes, so the whole distance traces into one graph): the
    # envelope is formed for every row and used where the segment meets the box.
    maybe = gap2 <= tol * tol
    value, t_in, idx = _line_envelope_min(u, d, h)
    inside = maybe & (value <= 0)
    t = torch.where(inside, t_in, t)
    pair = torch.where(inside & (idx >= 2), idx - 2, pair)
    return t, pair


def segment_box_sdf(
    segments: torch.Tensor, centers: torch.Tensor, half_extents: torch.Tensor
) -> torch.Tensor:
    """Exact min over a segment of the signed distance to an axis-aligned box (m).

    min_{t∈[0,1]} sdf_box(a + t (b − a)); see the module docstring for the method.

    Args:
        segments: (..., 2, 3) m.
        centers: (..., 3) m.
        half_extents: (..., 3) m, ≥ 0.

    Returns:
        (...) signed distances in m (the capsule radius is not subtracted).
    """
    _check_segments(segments)
    _check_points("centers", centers)
    _check_points("half_extents", half_extents)
    if not torch.compiler.is_compiling() and half_extents.numel() > 0 and bool((half_extents < 0).any()):
        raise ValueError("half_extents must be non-negative")
    a = segments[..., 0, :]
    d = segments[..., 1, :] - a
    u = a - centers
    h = half_extents.to(dtype=u.dtype, device=u.device)
    shape = torch.broadcast_shapes(u.shape, d.shape, h.shape)
    out_shape = shape[:-1]
    u = u.expand(shape).reshape(-1, 3)
    d = d.expand(shape).reshape(-1, 3)
    h = h.expand(shape).reshape(-1, 3)
    if u.shape[0] == 0:
        return u.new_zeros(out_shape)
    with torch.no_grad():
        t, pair = _segment_box_minimiser(
            u.detach().t().contiguous(), d.detach().t().contiguous(), h.detach().t().contiguous()
        )
    has_pair = pair >= 0
    # Vertex optimum of the penetrating case: recompute the intersection parameter of the two
    # active lines differentiably so the value is exactly the moving vertex (rows without one
    # keep t; computed densely so that the function has no data-dependent branch).
    p = pair.clamp_min(0)
    ii = torch.as_tensor(_PAIRS_I, device=u.device)[p].unsqueeze(-1)
    jj = torch.as_tensor(_PAIRS_J, device=u.device)[p].unsqueeze(-1)
    s = torch.cat([d, -d], dim=-1)
    b = torch.cat([u - h, -u - h], dim=-1)
    ds = (s.gather(-1, ii) - s.gather(-1, jj)).squeeze(-1)
    db = (b.gather(-1, jj) - b.gather(-1, ii)).squeeze(-1)
    use = has_pair & (ds != 0)
    t_v = (db / torch.where(use, ds, torch.ones_like(ds))).clamp(0.0, 1.0)
    t = torch.where(use, t_v, t)
    points = u + t.unsqueeze(-1) * d
    return _box_frame_sdf(points, h).reshape(out_shape)


def capsule_box_distance(
    segments: torch.Tensor,
    capsule_radius: float | torch.Tensor,
    centers: torch.Tensor,
    half_extents: torch.Tensor,
) -> torch.Tensor:
    """Signed surface distance between capsules and axis-aligned boxes (docs/model.md#frames, #nmpc: D_O).

    d = min_{t∈[0,1]} sdf_box(a + t (b − a)) − r_capsule: the exact gap when apart, negative
    when overlapping. Solved exactly (see module docstring); differentiable in all inputs.

    Args:
        segments: (..., 2, 3) m, capsule axis end points.
        capsule_radius: float or tensor broadcastable to (...), m, ≥ 0.
        centers: (..., 3) m, box centres.
        half_extents: (..., 3) m, box half side lengths (≥ 0; a cube of side s has s/2).

    Returns:
        (...) signed distances in m, broadcast over all leading dimensions.
    """
    capsule_radius = _as_nonnegative("capsule_radius", capsule_radius, segments)
    return segment_box_sdf(segments, centers, half_extents) - capsule_radius


def _obstacle_inputs(
    segments: torch.Tensor,
    capsule_radius: float | torch.Tensor,
    sphere_centers: torch.Tensor | None,
    sphere_radii: float | torch.Tensor | None,
    box_centers: torch.Tensor | None,
    box_half_extents: torch.Tensor | None,
    check_radii: bool = True,
) -> tuple[torch.Tensor | float, torch.Tensor | float | None, torch.Tensor | None]:
    """Validate the inputs of :func:`link_obstacle_distances`; returns the capsule radius, the
    sphere radii as (B|1, 1, S) (or a float) and the box half extents as (B|1, K, 3)."""
    _check_segments(segments)
    if segments.dim() != 4:
        raise ValueError(f"segments must have shape (B, L, 2, 3), got {tuple(segments.shape)}")
    bsz = segments.shape[0]
    nonnegative = _as_nonnegative if check_radii else _as_tensor_like
    r = nonnegative("capsule_radius", capsule_radius, segments)
    radii: torch.Tensor | float | None = None
    if sphere_centers is not None:
        _check_points("sphere_centers", sphere_centers)
        if sphere_centers.dim() != 3 or sphere_centers.shape[0] not in (1, bsz):
            raise ValueError(
                f"sphere_centers must have shape (B, S, 3) with B = {bsz} (or 1), "
                f"got {tuple(sphere_centers.shape)}"
            )
        n_sph = sphere_centers.shape[1]
        if sphere_radii is None:
            raise ValueError("sphere_radii is required when sphere_centers is given")
        radii = nonnegative("sphere_radii", sphere_radii, segments)
        if isinstance(radii, torch.Tensor):
            if radii.dim() == 1 and radii.shape[0] == n_sph:
                radii = radii.unsqueeze(0)
            if radii.dim() != 2 or radii.shape[1] != n_sph or radii.shape[0] not in (1, bsz):
                raise ValueError(
                    f"sphere_radii must have shape (S,) or (B, S) with S = {n_sph}, B = {bsz}, "
                    f"got {tuple(sphere_radii.shape)}"  # type: ignore[union-attr]
                )
            radii = radii.unsqueeze(1)  # (B|1, 1, S)
    elif sphere_radii is not None:
        raise ValueError("sphere_radii given without sphere_centers")
    he: torch.Tensor | None = None
    if box_centers is not None:
        _check_points("box_centers", box_centers)
        if box_centers.dim() != 3 or box_centers.shape[0] not in (1, bsz):
            raise ValueError(
                f"box_centers must have shape (B, K, 3) with B = {bsz} (or 1), "
                f"got {tuple(box_centers.shape)}"
            )
        n_box = box_centers.shape[1]
        if box_half_extents is None:
            raise ValueError("box_half_extents is required when box_centers is given")
        _check_points("box_half_extents", box_half_extents)
        he = box_half_extents
        if he.dim() == 2:
            he = he.unsqueeze(0)
        if he.dim() != 3 or he.shape[1] != n_box or he.shape[0] not in (1, bsz):
            raise ValueError(
                f"box_half_extents must have shape (K, 3) or (B, K, 3) with K = {n_box}, "
                f"B = {bsz}, got {tuple(box_half_extents.shape)}"
            )
    elif box_half_extents is not None:
        raise ValueError("box_half_extents given without box_centers")
    return r, radii, he


def _subtract_capsule_radius(dist: torch.Tensor, r: torch.Tensor | float) -> torch.Tensor:
    """(B, L, M) centre-line distances minus the capsule radius (one value or (L,) / (B, L))."""
    if isinstance(r, torch.Tensor):
        r = r.expand(dist.shape[0], dist.shape[1]).unsqueeze(-1)
    return dist - r


def link_obstacle_distances(
    segments: torch.Tensor,
    capsule_radius: float | torch.Tensor,
    sphere_centers: torch.Tensor | None = None,
    sphere_radii: float | torch.Tensor | None = None,
    box_centers: torch.Tensor | None = None,
    box_half_extents: torch.Tensor | None = None,
) -> torch.Tensor:
    """Signed surface distances between every link capsule and every obstacle.

    B may be a flattened batch (e.g. B·H configurations of a prediction horizon); obstacle
    tensors with a batch dimension of 1 broadcast over B. Without gradient (``torch.no_grad``,
    or no input requiring grad) this is :func:`link_obstacle_contacts`' distance, which skips
    the differentiable re-evaluation (same values).

    Args:
        segments: (B, L, 2, 3) m, link axis end points.
        capsule_radius: float, or tensor broadcastable to (B, L) (e.g. (L,) per link), m.
        sphere_centers: (B, S, 3) m, or None for no spheres.
        sphere_radii: (S,) or (B, S) m (a float is accepted too); required with spheres.
        box_centers: (B, K, 3) m, or None for no boxes.
        box_half_extents: (K, 3) or (B, K, 3) m; required with boxes.

    Returns:
        (B, L, S + K) distances in m: spheres first, then boxes. (B, L, 0) with no obstacles.
    """
    tensors = [t for t in (segments, capsule_radius, sphere_centers, sphere_radii, box_centers, box_half_extents)
               if isinstance(t, torch.Tensor)]
    if not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors)):
        return link_obstacle_contacts(segments, capsule_radius, sphere_centers, sphere_radii, box_centers,
                                      box_half_extents).distances
    r, radii, he = _obstacle_inputs(segments, capsule_radius, sphere_centers, sphere_radii, box_centers,
                                    box_half_extents)
    bsz, n_links = segments.shape[:2]
    parts: list[torch.Tensor] = []
    seg = segments.unsqueeze(2)  # (B, L, 1, 2, 3)
    if sphere_centers is not None:
        assert radii is not None
        parts.append(capsule_sphere_distance(seg, 0.0, sphere_centers.unsqueeze(1), radii))
    if box_centers is not None:
        assert he is not None
        parts.append(segment_box_sdf(seg, box_centers.unsqueeze(1), he.unsqueeze(1)))
    if not parts:
        return segments.new_zeros(bsz, n_links, 0)
    dist = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
    return _subtract_capsule_radius(dist, r)


class LinkContacts(NamedTuple):
    """Closest points of every capsule–obstacle pair (no gradient), B configurations, L
    capsules, M = S + K obstacles (spheres first).

    distances: (B, L, M) m, the signed surface distances of :func:`link_obstacle_distances`.
    t: (B, L, M), the parameter of the closest point a + t (b − a) on the capsule axis.
    normals: (B, L, M, 3), ∂distance/∂p at that point p (the unit outward normal of the
        obstacle's distance field; for a penetrating segment whose optimum is the crossing of
        two box faces, the combination of their normals that makes the optimum stationary).

    By the envelope theorem ∂distance/∂a = (1 − t)·normal and ∂distance/∂b = t·normal for the
    capsule end points a, b (exact wherever the distance is differentiable).
    """

    distances: torch.Tensor
    t: torch.Tensor
    normals: torch.Tensor


def _sphere_contacts(a: torch.Tensor, d: torch.Tensor, centers: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Segment a + t d (B, L, 1, 3) against centres (B|1, 1, S, 3): axis-to-centre distance,
    t and unit normal, (B, L, S) and (B, L, S, 3)."""
    w = centers - a
    len2 = (d * d).sum(-1).clamp_min(torch.finfo(d.dtype).tiny)
    t = ((w * d).sum(-1) / len2).clamp(0.0, 1.0)
    diff = (a + t.unsqueeze(-1) * d) - centers  # closest axis point minus centre
    norm = torch.linalg.vector_norm(diff, dim=-1)
    return norm, t, diff / norm.clamp_min(torch.finfo(d.dtype).tiny).unsqueeze(-1)


def _box_outside(u: torch.Tensor, d: torch.Tensor, h: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Minimiser t (...) of F(t) = Σ_i relu(|u_i + t d_i| − h_i)² on [0, 1] (exact), the
    closest point x (..., 3), its excess relu(|x| − h) (..., 3) and ‖excess‖ = √F(t) (...).

    F' is continuous, non-decreasing and linear between the knots where a coordinate crosses a
    face plane (and 0, 1): the root lies between the last knot with F' < 0 and the first with
    F' ≥ 0, found without sorting, and is interpolated linearly. Inputs (..., 3), box frame.
    """
    knots = (torch.cat([h, -h], -1) - torch.cat([u, u], -1)) / torch.cat([d, d], -1)
    knots = torch.cat([_constant("ends", u).expand(*knots.shape[:-1], 2),
                       knots.nan_to_num(0.0, 2.0, -1.0).clamp(0.0, 1.0)], -1)  # (..., 8)
    x = u.unsqueeze(-2) + knots.unsqueeze(-1) * d.unsqueeze(-2)  # (..., 8, 3)
    hk = h.unsqueeze(-2)
    slope = ((x - torch.clamp(x, -hk, hk)) * d.unsqueeze(-2)).sum(-1)  # F'/2 at the knots
    neg = slope < 0
    pos = ~neg
    t_lo = knots.masked_fill(pos, 0.0).amax(-1)
    t_hi = knots.masked_fill(neg, 1.0).amin(-1)
    g_lo = slope.masked_fill(pos, -math.inf).amax(-1)
    g_hi = slope.masked_fill(neg, math.inf).amin(-1)
    frac = (g_lo / (g_lo - g_hi)).nan_to_num(0.0, 0.0, 0.0).clamp(0.0, 1.0)
    t = torch.lerp(t_lo, t_hi, frac)
    x = u + t.unsqueeze(-1) * d
    excess = (x.abs() - h).clamp_min(0.0)
    return t, x, excess, torch.linalg.vector_norm(excess, dim=-1)


def _box_inside(u: torch.Tensor, d: torch.Tensor, h: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """min over t ∈ [0, 1] of the envelope max_k l_k(t) of the six lines l = ±x_i(t) − h_i
    (the signed distance where the segment meets the box), its t and the normal (..., 3).

    The envelope is convex and piecewise linear: its minimum is at an end point or where two
    lines cross (17 candidates). At a crossing of lines with slopes s_i, s_j of opposite sign the
    derivative is λ ∇l_i + (1 − λ) ∇l_j, λ = s_j / (s_j − s_i) (the combination in which t drops
    out); elsewhere that of the highest line."""
    s = torch.cat([d, -d], -1)  # (..., 6) slopes
    b = torch.cat([u, -u], -1) - torch.cat([h, h], -1)  # offsets
    diff = _constant("pair_diff", u)
    t = (-(b @ diff) / (s @ diff)).nan_to_num(0.0, 0.0, 0.0).clamp(0.0, 1.0)  # (..., 15) crossings
    t = torch.cat([_constant("ends", u).expand(*t.shape[:-1], 2), t], -1)
    value, i = (t.unsqueeze(-1) * s.unsqueeze(-2) + b.unsqueeze(-2)).amax(-1).min(-1)
    t = t.gather(-1, i.unsqueeze(-1)).squeeze(-1)
    top, idx = (t.unsqueeze(-1) * s + b).topk(2, dim=-1)
    s2 = s.expand(*idx.shape[:-1], 6).gather(-1, idx)
    scale = u.abs().amax(-1) + d.abs().amax(-1) + h.amax(-1)
    vertex = ((top[..., 0] - top[..., 1] <= 64.0 * torch.finfo(u.dtype).eps * scale)
              & (s2[..., 0] * s2[..., 1] < 0) & (t > 0) & (t < 1))
    lam = torch.where(vertex, s2[..., 1] / (s2[..., 1] - s2[..., 0]).where(vertex, 1.0), 1.0).unsqueeze(-1)
    g2 = _constant("line_grads", u)[idx]  # (..., 2, 3)
    return value, t, lam * g2[..., 0, :] + (1.0 - lam) * g2[..., 1, :]


def _box_contacts(u: torch.Tensor, d: torch.Tensor, h: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Segment u + t d against the box [−h, h] (inputs (..., 3), box frame): signed
    distance, t (...) and normal (..., 3) (see :class:`LinkContacts`).

    The closest point of the segment outside the box (:func:`_box_outside`) decides; where the
    segment may meet the box (F(t*) ≈ 0) the envelope of :func:`_box_inside` gives the
    (negative) distance. That second part runs only when some segment needs it (eager), always
    when traced (no data-dependent branch in a graph).
    """
    t, x, excess, out = _box_outside(u, d, h)
    n_out = torch.sign(x) * excess / out.clamp_min(torch.finfo(x.dtype).tiny).unsqueeze(-1)
    # √F(t*) is zero up to rounding where the segment meets the box (metre-scale scenes)
    maybe = out <= 1e3 * torch.finfo(x.dtype).eps
    if not torch.compiler.is_compiling() and not bool(maybe.any()):
        return out, t, n_out
    v_in, t_in, n_in = _box_inside(u, d, h)
    inside = maybe & (v_in <= 0)
    return (torch.where(inside, v_in, out), torch.where(inside, t_in, t),
            torch.where(inside.unsqueeze(-1), n_in, n_out))


@torch.no_grad()
def link_obstacle_contacts(
    segments: torch.Tensor,
    capsule_radius: float | torch.Tensor,
    sphere_centers: torch.Tensor | None = None,
    sphere_radii: float | torch.Tensor | None = None,
    box_centers: torch.Tensor | None = None,
    box_half_extents: torch.Tensor | None = None,
    check_radii: bool = True,
) -> LinkContacts:
    """Distances, closest points and normals of every capsule–obstacle pair (no gradient).

    Same arguments and distances as :func:`link_obstacle_distances`; the closest points and
    normals give the distances' derivatives in the capsule end points (:class:`LinkContacts`),
    which is what the analytic NMPC derivatives (:mod:`nnmpc.mpc.rollout`) use. Shapes are
    always checked; ``check_radii=False`` skips the value check of the radii (≥ 0), for callers
    that evaluate the same validated geometry many times.
    """
    r, radii, he = _obstacle_inputs(segments, capsule_radius, sphere_centers, sphere_radii, box_centers,
                                    box_half_extents, check_radii)
    bsz, n_links = segments.shape[:2]
    seg = segments.unsqueeze(2)  # (B, L, 1, 2, 3)
    a = seg[..., 0, :]
    d = seg[..., 1, :] - a
    dist, ts, normals = [], [], []
    if sphere_centers is not None:
        assert radii is not None
        norm, t, nrm = _sphere_contacts(a, d, sphere_centers.unsqueeze(1))
        dist.append(norm - radii)
        ts.append(t)
        normals.append(nrm)
    if box_centers is not None:
        assert he is not None
        value, t, nrm = _box_contacts(a - box_centers.unsqueeze(1), d, he.unsqueeze(1).to(a.dtype))
        shape = (bsz, n_links, box_centers.shape[1])
        dist.append(value.expand(shape))
        ts.append(t.expand(shape))
        normals.append(nrm.expand(*shape, 3))
    if not dist:
        empty = segments.new_zeros(bsz, n_links, 0)
        return LinkContacts(empty, empty, segments.new_zeros(bsz, n_links, 0, 3))
    if len(dist) == 1:
        return LinkContacts(_subtract_capsule_radius(dist[0], r), ts[0], normals[0])
    return LinkContacts(_subtract_capsule_radius(torch.cat(dist, -1), r), torch.cat(ts, -1), torch.cat(normals, -2))


def min_clearance(distances: torch.Tensor) -> torch.Tensor:
    """Smallest distance per batch element, D_O of docs/model.md#nmpc.

    Args:
        distances: (B, L, M) m, from :func:`link_obstacle_distances`.

    Returns:
        (B,) min over links and obstacles; +inf where there are no obstacles (M = 0 or L = 0).
    """
    if not isinstance(distances, torch.Tensor) or distances.dim() != 3:
        shape = tuple(distances.shape) if isinstance(distances, torch.Tensor) else distances
        raise ValueError(f"distances must have shape (B, L, M), got {shape}")
    if distances.shape[1] == 0 or distances.shape[2] == 0:
        return distances.new_full((distances.shape[0],), float("inf"))
    return distances.amin(dim=(-2, -1))
