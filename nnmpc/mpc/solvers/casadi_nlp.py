"""CasADi baseline (``solver=casadi``): the same NMPC problem posed symbolically and solved by
IPOPT or SQP (docs/model.md#nmpc).

What a control engineer would reach for instead of nnmpc's shooting solver: the learned joint
MLPs, the arm's kinematics, the link–obstacle distances and the cost [4] with its penalties,
written as one CasADi SX expression J(x, p), exact first and second derivatives from CasADi's
algorithmic differentiation, and ``nlpsol`` with IPOPT (interior point) or ``sqpmethod`` (SQP
with qpOASES or OSQP as its QP solver).

- Decision variables x = u / u_max ∈ [−1, 1]^{N_C·n} (simple bounds, per-joint u_max; the plan
  flattened step-major, as :class:`~nnmpc.mpc.solvers.SLSQP` orders it); the last input is
  held for j ≥ N_C (eq. [3]).
- Parameters p (one vector per problem, packed by :meth:`CasadiNMPC.pack`): θ(k), θ(k−1),
  u(k−1), the desired points over the horizon, the sphere centres over the horizon and their
  radii, the box centres and half extents, the joint nets' hidden layer (scaling folded in, read
  from the model at every solve), the per-instance output layers w_out (adapted online) and the
  controller's input and output offsets. Online adaptation therefore needs no rebuild: the
  function is built once per layout (model shape, N_P, N_C, number of spheres and boxes, cost
  constants, kinematics and capsules, u_max) and cached (:attr:`CasadiSolver.build_time`).
- The model is :class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor` (every input set: a
  joint's own input or all of them, with or without the previous one; both targets); the cost
  terms are those of :mod:`nnmpc.mpc.costs`, read with their weights and constants; anything else
  raises ``TypeError``.
- Distances reproduce :mod:`nnmpc.geometry` (tested to 1e-9): capsule–sphere by the clamped
  projection, capsule–box by the same exact algorithm as the torch code (the root of the
  piecewise-linear F' between sorted knots when the segment misses the box, the 17-candidate
  line envelope when it meets it), written with ``if_else``/``fmin``/``fmax`` and a fixed number
  of steps. The minimising segment parameter stays a differentiable expression (the torch code
  detaches it and relies on the envelope theorem, which gives the same gradient), so the Hessian
  that IPOPT gets is the exact Hessian of the min-distance function.

Warm start and fallback are :class:`~nnmpc.mpc.solvers.base.Solver`'s: the shifted previous plan
(:func:`~nnmpc.mpc.objective.fallback_plan`), optionally more starts (``multi_start``), and a
problem whose solve fails (non-finite problem, solver exception, non-finite result) falls back
to the shifted previous plan. IPOPT's bound multipliers are warm-started too when
``previous_plan`` is the plan this solver returned last, and a row whose solution is worse than
its start keeps the start (J never exceeds the warm start's J).

casadi is an optional dependency (``pip install -e '.[bench]'``); it is imported when a solver
is constructed, not when this module is.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import torch

from nnmpc.mpc.costs import (
    ClearancePenalty,
    CostTerm,
    JointLimitPenalty,
    JointVelocityPenalty,
    ObstacleCost,
    PostureCost,
    TrackingCost,
)
from nnmpc.mpc.objective import MPCObjective, SolveResult
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, Solver
from nnmpc.params import Rule, check_fields, gt, int_ge, options_from
from nnmpc.predictors.joint_mlp import JointMLPPredictor

__all__ = ["METHODS", "CasadiNMPC", "CasadiOptions", "CasadiSolver", "import_casadi", "layout_key"]

log = logging.getLogger(__name__)

METHODS = ("ipopt", "sqpmethod")
QP_SOLVERS = ("qpoases", "osqp")
CONVEXIFY = ("eigen-clip", "eigen-reflect", "regularize")
# The six lines of the penetrating box case and their 15 pairs, as in nnmpc.geometry.
_PAIRS = list(itertools.combinations(range(6), 2))
_F64 = torch.float64
# what the symbolic kinematics reads from SerialChainKinematics (the capsule buffers where the
# kinematics has several capsules per link; else one capsule per link, joint origin to joint origin)
_KINEMATICS_BUFFERS = ("base_rot", "base_pos", "origin_rot", "origin_pos", "axes_local", "tool_pos",
                       "capsule_points", "capsule_radii", "capsule_links")


def import_casadi() -> Any:
    """The ``casadi`` module, or an ImportError that says how to install it."""
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - exercised only without casadi
        raise ImportError(
            "solver=casadi needs the optional dependency casadi: pip install -e '.[bench]'"
        ) from exc
    return casadi


# ----------------------------------------------------------------------------- geometry
def _clip(ca: Any, x: Any, lo: Any, hi: Any) -> Any:
    """min(max(x, lo), hi), torch.clamp's order."""
    return ca.fmin(ca.fmax(x, lo), hi)


def _safe_norm(ca: Any, sq: Any) -> Any:
    """√sq with a zero derivative at sq = 0 (as torch's vector_norm), not NaN."""
    return ca.if_else(sq > 0, ca.sqrt(sq), 0)


def capsule_sphere_expr(ca: Any, a: list, b: list, center: list, radius: Any) -> Any:
    """min_t ‖a + t (b − a) − c‖ − r (m), the capsule radius not subtracted
    (:func:`nnmpc.geometry.capsule_sphere_distance`); a, b, center: 3 SX scalars each."""
    d = [b[i] - a[i] for i in range(3)]
    w = [center[i] - a[i] for i in range(3)]
    len2 = ca.fmax(d[0] * d[0] + d[1] * d[1] + d[2] * d[2], np.finfo(np.float64).tiny)
    t = _clip(ca, (w[0] * d[0] + w[1] * d[1] + w[2] * d[2]) / len2, 0.0, 1.0)
    diff = [a[i] + t * d[i] - center[i] for i in range(3)]
    return _safe_norm(ca, diff[0] * diff[0] + diff[1] * diff[1] + diff[2] * diff[2]) - radius


def _box_frame_sdf(ca: Any, x: list, h: list) -> Any:
    """Exact signed distance of a point x (box frame, 3 scalars) to the box of half extents h."""
    q = [ca.fabs(x[i]) - h[i] for i in range(3)]
    pos = [ca.fmax(qi, 0.0) for qi in q]
    outside = _safe_norm(ca, pos[0] * pos[0] + pos[1] * pos[1] + pos[2] * pos[2])
    inside = ca.fmin(ca.fmax(ca.fmax(q[0], q[1]), q[2]), 0.0)
    return outside + inside


def segment_box_expr(ca: Any, a: list, b: list, center: list, half: list, t: Any = None) -> Any:
    """min_{t∈[0,1]} sdf_box(a + t (b − a)) (m) as an expression: the algorithm of
    :func:`nnmpc.geometry.segment_box_sdf`, step for step, with a fixed number of operations.

    Misses the box: F(t) = Σ relu(|x_i(t)| − h_i)² is convex with a piecewise-linear derivative
    whose knots are where x_i(t) = ±h_i; the root of F' is interpolated between the largest knot
    with F' < 0 and the smallest with F' ≥ 0. Meets the box: the minimum of the upper envelope
    of six lines, over t = 0, t = 1 and the 15 pairwise crossings (the first minimal candidate,
    as torch's ``min``). a, b, center, half: 3 SX scalars each. ``t``: the segment parameter to
    use instead of the minimiser (:func:`segment_box_t`), e.g. a symbol held fixed while
    differentiating, as the torch code detaches it (the same first derivatives by the envelope
    theorem, from a much smaller derivative graph)."""
    if t is None:
        t = segment_box_t(ca, a, b, center, half)
    u = [a[i] - center[i] for i in range(3)]
    d = [b[i] - a[i] for i in range(3)]
    return _box_frame_sdf(ca, [u[i] + t * d[i] for i in range(3)], list(half))


def segment_box_t(ca: Any, a: list, b: list, center: list, half: list) -> Any:
    """The minimising segment parameter t ∈ [0, 1] of :func:`segment_box_expr`."""
    u = [a[i] - center[i] for i in range(3)]
    d = [b[i] - a[i] for i in range(3)]
    h = list(half)

    def half_slope(t: Any) -> Any:  # F'(t) / 2
        out = 0
        for i in range(3):
            x = u[i] + t * d[i]
            out = out + (x - _clip(ca, x, -h[i], h[i])) * d[i]
        return out

    knots: list[Any] = [0.0, 1.0]
    for sign in (1.0, -1.0):
        for i in range(3):
            nonzero = d[i] != 0
            d_safe = ca.if_else(nonzero, d[i], 1.0)
            cross = ca.if_else(nonzero, (sign * h[i] - u[i]) / d_safe, 0.0)
            knots.append(_clip(ca, cross, 0.0, 1.0))
    t_lo: Any = 0.0
    t_hi: Any = 1.0
    for k in knots:
        neg = half_slope(k) < 0
        t_lo = ca.fmax(t_lo, ca.if_else(neg, k, 0.0))
        t_hi = ca.fmin(t_hi, ca.if_else(neg, 1.0, k))
    g_lo, g_hi = half_slope(t_lo), half_slope(t_hi)
    denom = g_hi - g_lo
    pos = denom > 0
    frac = _clip(ca, ca.if_else(pos, -g_lo / ca.if_else(pos, denom, 1.0), 0.0), 0.0, 1.0)
    t_out = t_lo + frac * (t_hi - t_lo)

    x = [u[i] + t_out * d[i] for i in range(3)]
    gap2 = 0
    for i in range(3):
        e = x[i] - _clip(ca, x[i], -h[i], h[i])
        gap2 = gap2 + e * e
    amax = lambda v: ca.fmax(ca.fmax(v[0], v[1]), v[2])  # noqa: E731
    scale = amax([ca.fabs(ui) for ui in u]) + amax([ca.fabs(di) for di in d]) + amax(h)
    tol = 64.0 * np.finfo(np.float64).eps * scale
    maybe = gap2 <= tol * tol

    s = d + [-di for di in d]
    c = [u[i] - h[i] for i in range(3)] + [-u[i] - h[i] for i in range(3)]
    cands: list[Any] = [0.0, 1.0]
    for i, j in _PAIRS:
        ds = s[i] - s[j]
        ok = ds != 0
        t_pair = ca.if_else(ok, (c[j] - c[i]) / ca.if_else(ok, ds, 1.0), 0.0)
        cands.append(_clip(ca, t_pair, 0.0, 1.0))
    def envelope(t: Any) -> Any:
        env = s[0] * t + c[0]
        for k in range(1, 6):
            env = ca.fmax(env, s[k] * t + c[k])
        return env

    best_v, best_t = envelope(cands[0]), cands[0]
    for t in cands[1:]:
        env = envelope(t)
        better = env < best_v  # strict: the first minimal candidate wins, as torch's min
        best_v = ca.if_else(better, env, best_v)
        best_t = ca.if_else(better, t, best_t)
    return ca.if_else(ca.logic_and(maybe, best_v <= 0), best_t, t_out)


# ----------------------------------------------------------------------------- the problem
@dataclass(frozen=True)
class _Block:
    offset: int
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        return math.prod(self.shape)


def _term_signature(name: str, term: CostTerm) -> tuple:
    """The constants of a cost term (the cache key of the symbolic function)."""
    if isinstance(term, TrackingCost):
        return name, "tracking", term.weight, term.d_min, term.d_max, term.epsilon
    if isinstance(term, ObstacleCost):
        return name, "obstacle", term.weight, term.d_min, term.d_max, term.smoothing
    if isinstance(term, JointVelocityPenalty):
        return name, "velocity", term.sample_time, tuple(term.limit.tolist()), term.weight
    if isinstance(term, JointLimitPenalty):
        return (name, "limits", term.weight, tuple(term.lower.tolist()), tuple(term.upper.tolist()))
    if isinstance(term, ClearancePenalty):
        return name, "clearance", term.d_safe, term.weight
    if isinstance(term, PostureCost):
        return (name, "posture", term.active, term.weight, tuple(term.nominal.tolist()),
                tuple(term.joint_weights.tolist()))
    raise TypeError(
        f"CasadiSolver: cost term {name!r} ({type(term).__name__}) has no CasADi form; "
        "supported: TrackingCost, ObstacleCost, JointVelocityPenalty, JointLimitPenalty, ClearancePenalty, "
        "PostureCost"
    )


def layout_key(objective: MPCObjective, n_spheres: int, n_boxes: int) -> tuple:
    """What the symbolic function is built for: the model's shape, N_P, N_C, the obstacle layout,
    the cost terms' constants and the kinematics (not the weights, offsets or problem data, which
    are parameters)."""
    model, kin = objective.model, objective.rollout.kinematics
    shape = tuple(getattr(model, k, None) for k in ("n_joints", "hidden", "n_inputs", "target", "inputs"))
    terms = tuple(_term_signature(k, t) for k, t in objective.cost.terms.items())  # type: ignore[arg-type]
    geometry = tuple(None if getattr(kin, b, None) is None else getattr(kin, b).detach().cpu().numpy().tobytes()
                     for b in _KINEMATICS_BUFFERS)
    return (type(model).__name__, shape, objective.horizon, objective.control_horizon, int(n_spheres),
            int(n_boxes), terms, geometry)


class CasadiNMPC:
    """J(x, p) and its terms for one problem layout, as CasADi SX functions.

    Args:
        objective: the NMPC objective whose model, kinematics, cost and horizons are posed.
        u_max: (n,) input bounds (x = u / u_max).
        n_spheres, n_boxes: obstacle layout S, K.
        detach_segment: the capsule–box distances read their segment parameters from held
            symbols (``segment_t``: t, or the two envelope lines whose crossing it is, see
            :meth:`_segment_box`) instead of the minimisers' expressions: differentiate with
            them held (the same first derivatives; for first-order models of the problem, not
            for the exact Hessian IPOPT uses). ``function``, ``gradient`` and ``total`` have
            them substituted by the minimiser.

    Attributes:
        function: ``J(x, p) -> (J, terms (N_P, n_terms))``, SX.
        x, p: the symbols; ``names``: the cost terms' names, the columns of ``terms``.
        blocks: name → position of each parameter block in p.
        thetas, ees, dists: the predicted fields per step (N_P lists of n joint angles, of 3 EE
            coordinates and of C·M distances), SX.
        terms: the (N_P, n_terms) SX matrix of weighted term values.
    """

    def __init__(self, objective: MPCObjective, u_max: np.ndarray, n_spheres: int, n_boxes: int,
                 detach_segment: bool = False):
        ca = import_casadi()
        model = objective.model
        if not isinstance(model, JointMLPPredictor):
            raise TypeError(
                f"CasadiSolver: the model must be a JointMLPPredictor (the learned joint MLPs), "
                f"got {type(model).__name__}"
            )
        self.n, self.h, self.n_in = model.n_joints, model.hidden, model.n_inputs
        self.n_p, self.n_c = objective.horizon, objective.control_horizon
        self.n_spheres, self.n_boxes = int(n_spheres), int(n_boxes)
        self.uses_previous_input = model.uses_previous_input
        self.couples_inputs = model.couples_inputs  # "all" inputs: every net reads every u
        self.detach_segment = bool(detach_segment)
        self._segment_t: list[Any] = []
        self._segment_t_expr: list[Any] = []
        self.segment_ends: list[list[Any]] = []  # per step and capsule: a then b (6 SX), for held t
        self.increment = model.target == "increment"
        n, n_p, S, K = self.n, self.n_p, self.n_spheres, self.n_boxes
        shapes: dict[str, tuple[int, ...]] = {
            "theta": (n,), "theta_prev": (n,), "u_prev": (n,), "desired": (n_p, 3),
            "sphere_centers": (n_p, S, 3), "sphere_radii": (S,), "box_centers": (K, 3),
            "box_half_extents": (K, 3), "w_hidden": (n, self.h, self.n_in), "b_hidden": (n, self.h),
            "w_out": (n, self.h + 1), "output_offset": (n,), "input_offset": (n,),
        }
        self.blocks: dict[str, _Block] = {}
        off = 0
        for name, shape in shapes.items():
            self.blocks[name] = _Block(off, shape)
            off += self.blocks[name].size
        self.n_params = off
        x = ca.SX.sym("x", self.n_c * n)
        p = ca.SX.sym("p", self.n_params)
        self.x, self.p = x, p
        theta = self._take("theta")
        thetas = self._rollout(ca, u_max)
        ees, dists = self._distances(ca, objective.rollout.kinematics, thetas)
        desired = self._take("desired")
        self.names = list(objective.cost.terms.keys())
        columns = []
        for term in objective.cost.terms.values():
            col = []
            for j in range(n_p):
                prev_theta = theta if j == 0 else thetas[j - 1]
                col.append(self._term(ca, term, thetas[j], list(prev_theta), ees[j], desired[j],  # type: ignore[arg-type]
                                      dists[j]))
            columns.append(ca.vertcat(*col))
        terms = ca.horzcat(*columns)  # (N_P, n_terms)
        self.thetas, self.ees, self.dists, self.terms = thetas, ees, dists, terms
        total = self.substitute(ca.sum1(ca.sum2(terms)))
        self.function = ca.Function("nnmpc_J", [x, p], [total, self.substitute(terms)], ["x", "p"], ["J", "terms"])
        self.gradient = ca.Function("nnmpc_grad_J", [x, p], [ca.gradient(total, x)], ["x", "p"], ["g"])
        self.total = total

    def _take(self, name: str) -> np.ndarray:
        """A parameter block of p as a row-major object array of SX."""
        blk = self.blocks[name]
        arr = np.empty(blk.size, dtype=object)
        arr[:] = [self.p[blk.offset + i] for i in range(blk.size)]
        return arr.reshape(blk.shape)

    def _rollout(self, ca: Any, u_max: np.ndarray) -> list[list[Any]]:
        """θ(k+1…k+N_P) of the joint MLPs (:meth:`JointMLPPredictor.rollout`), symbolic in x, p."""
        n, h, n_p, x = self.n, self.h, self.n_p, self.x
        theta, theta_prev = self._take("theta"), self._take("theta_prev")
        v_off = self._take("input_offset")
        u = [[u_max[i] * x[min(j, self.n_c - 1) * n + i] + v_off[i] for i in range(n)] for j in range(n_p)]
        u_prev = [self._take("u_prev")[i] + v_off[i] for i in range(n)]
        w_hid, b_hid = self._take("w_hidden"), self._take("b_hidden")
        w_out, d_out = self._take("w_out"), self._take("output_offset")
        thetas: list[list[Any]] = []
        cur, prev = list(theta), list(theta_prev)
        for j in range(n_p):
            nxt = []
            for i in range(n):
                last = u[j - 1] if j > 0 else u_prev
                z = cur + [cur[k] - prev[k] for k in range(n)]
                z += list(u[j]) if self.couples_inputs else [u[j][i]]
                if self.uses_previous_input:
                    z += list(last) if self.couples_inputs else [last[i]]
                out = 0
                for m in range(h):
                    pre = b_hid[i, m]
                    for k in range(self.n_in):
                        pre = pre + w_hid[i, m, k] * z[k]
                    out = out + w_out[i, m] * ca.tanh(pre)
                bias = w_out[i, h] + d_out[i]
                nxt.append(out + (cur[i] + bias) if self.increment else out + bias)
            thetas.append(nxt)
            prev, cur = cur, nxt
        return thetas

    @staticmethod
    def _frames(ca: Any, kin: Any) -> Any:
        """q ↦ (joint rotations, joint origins, EE position), symbolic
        (:meth:`~nnmpc.robot.kinematics.SerialChainKinematics.frames`)."""
        def buf(name: str) -> np.ndarray:
            return getattr(kin, name).detach().to(_F64).cpu().numpy()

        base_rot, base_pos = ca.DM(buf("base_rot")), ca.DM(buf("base_pos"))
        o_rot, o_pos, axes, tool = buf("origin_rot"), buf("origin_pos"), buf("axes_local"), buf("tool_pos")
        eye = np.eye(3)

        def frames(q: list[Any]) -> tuple[list[Any], list[Any], Any]:
            rot, pos = base_rot, base_pos
            rotations, origins = [], []
            for jj in range(len(q)):
                c, s = ca.cos(q[jj]), ca.sin(q[jj])
                a = axes[jj]
                skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                joint_rot = c * ca.DM(eye) + s * ca.DM(skew) + (1 - c) * ca.DM(np.outer(a, a))
                local = ca.mtimes(ca.DM(o_rot[jj]), joint_rot)
                pos = pos + ca.mtimes(rot, ca.DM(o_pos[jj]))
                rot = ca.mtimes(rot, local)
                rotations.append(rot)
                origins.append(pos)
            ee = origins[-1] + ca.mtimes(rot, ca.DM(tool))
            return rotations, origins, ee

        return frames

    def _distances(self, ca: Any, kin: Any, thetas: list[list[Any]]) -> tuple[list[list[Any]], list[list[Any]]]:
        """(EE positions, capsule–obstacle distances (C·M per step, for each capsule its spheres
        then its boxes)) at every predicted step, symbolic."""
        n, S, K = self.n, self.n_spheres, self.n_boxes
        frames = self._frames(ca, kin)
        caps_r = kin.capsule_radii.detach().to(_F64).cpu().numpy()  # (C,) m
        # capsule_points (C, 2, 3) m in the frames of links capsule_links (C,); without them, link
        # j's capsule spans joint j's origin to joint j+1's (the end effector for the last link)
        has_points = hasattr(kin, "capsule_points")
        caps_pts = kin.capsule_points.detach().to(_F64).cpu().numpy() if has_points else None
        caps_link = kin.capsule_links.detach().cpu().numpy().astype(int) if has_points else np.arange(n)
        self.n_capsules = len(caps_r)
        sph_c, sph_r = self._take("sphere_centers"), self._take("sphere_radii")
        box_c, box_h = self._take("box_centers"), self._take("box_half_extents")
        ees, dists = [], []
        for j in range(self.n_p):
            rotations, origins, ee = frames(thetas[j])
            ees.append([ee[i] for i in range(3)])
            row = []  # (C, M) row-major: for each capsule, spheres then boxes
            for c_i in range(self.n_capsules):
                link = int(caps_link[c_i])
                if caps_pts is not None:
                    ends = [ca.mtimes(rotations[link], ca.DM(caps_pts[c_i, k])) + origins[link] for k in range(2)]
                else:
                    ends = [origins[link], origins[link + 1] if link + 1 < n else ee]
                a_pt, b_pt = ([e[i] for i in range(3)] for e in ends)
                self.segment_ends.append(a_pt + b_pt)
                r_caps = float(caps_r[c_i])
                for sp in range(S):
                    row.append(capsule_sphere_expr(ca, a_pt, b_pt, list(sph_c[j, sp]), sph_r[sp]) - r_caps)
                for bx in range(K):
                    row.append(self._segment_box(ca, a_pt, b_pt, list(box_c[bx]), list(box_h[bx])) - r_caps)
            dists.append(row)
        return ees, dists

    #: held parameters per capsule–box pair with ``detach_segment``: t, the vertex flag, and the
    #: one-hot choices of the two envelope lines that cross there (6 each)
    HELD_PER_PAIR = 14

    def _segment_box(self, ca: Any, a: list, b: list, center: list, half: list) -> Any:
        """A capsule axis–box distance; with ``detach_segment`` at held parameters: the segment
        parameter t, or, where the penetrating case's optimum is the crossing of two envelope
        lines i, j (flag 1, their one-hot choices w_i, w_j), that crossing
        t = (c_j − c_i) / (s_i − s_j) recomputed from the segment, so that the derivative is the
        moving vertex's (as :func:`nnmpc.geometry.segment_box_sdf` does)."""
        if not self.detach_segment:
            return segment_box_expr(ca, a, b, center, half)
        k = len(self._segment_t) // self.HELD_PER_PAIR
        held = [ca.SX.sym(f"t{k}_{i}") for i in range(self.HELD_PER_PAIR)]
        self._segment_t.extend(held)
        self._segment_t_expr.extend([segment_box_t(ca, a, b, center, half)] + [ca.SX(0.0)] * 13)
        u = [a[i] - center[i] for i in range(3)]
        d = [b[i] - a[i] for i in range(3)]
        slopes = d + [-di for di in d]
        offsets = [u[i] - half[i] for i in range(3)] + [-u[i] - half[i] for i in range(3)]
        s_i = sum(held[2 + q] * slopes[q] for q in range(6))
        s_j = sum(held[8 + q] * slopes[q] for q in range(6))
        c_i = sum(held[2 + q] * offsets[q] for q in range(6))
        c_j = sum(held[8 + q] * offsets[q] for q in range(6))
        use = ca.logic_and(held[1] > 0.5, s_i != s_j)
        vertex = _clip(ca, (c_j - c_i) / ca.if_else(use, s_i - s_j, 1.0), 0.0, 1.0)
        return segment_box_expr(ca, a, b, center, half, ca.if_else(use, vertex, held[0]))

    @property
    def segment_t(self) -> list[Any]:
        """The held segment parameters (``detach_segment``), :attr:`HELD_PER_PAIR` per step,
        capsule and box in that order (empty without boxes or without ``detach_segment``)."""
        return list(self._segment_t)

    def substitute(self, expr: Any) -> Any:
        """``expr`` with the held segment parameters replaced by their minimisers (a no-op
        without ``detach_segment``)."""
        if not self._segment_t:
            return expr
        ca = import_casadi()
        return ca.substitute(expr, ca.vertcat(*self._segment_t), ca.vertcat(*self._segment_t_expr))

    @staticmethod
    def _term(ca: Any, term: CostTerm, th: list, th_prev: list, ee: list, desired: np.ndarray, dist: list) -> Any:
        """One cost term at one step j (:mod:`nnmpc.mpc.costs`), weighted."""
        if isinstance(term, TrackingCost):
            sq = sum((ee[i] - desired[i]) * (ee[i] - desired[i]) for i in range(3))
            d = _safe_norm(ca, sq) if term.epsilon == 0.0 else ca.sqrt(sq + term.epsilon**2) - term.epsilon
            d = _clip(ca, d, term.d_min, term.d_max)
            return (term.scale * term.offset) * ca.expm1(d - term.d_min)
        if isinstance(term, ObstacleCost):
            if not dist:
                return ca.SX(0.0)
            if term.smoothing == 0.0:
                d = ca.mmin(ca.vertcat(*dist))
            else:
                z = ca.vertcat(*dist) * (-1.0 / term.smoothing)
                top = ca.mmax(z)
                d = -term.smoothing * (top + ca.log(ca.sum1(ca.exp(z - top))))
            d = _clip(ca, d, term.d_min, term.d_max)
            return (term.scale * term.offset) * ca.expm1(term.d_max - d)
        if isinstance(term, JointVelocityPenalty):
            limit = term.limit.tolist()
            out = 0
            for i in range(len(th)):
                v = ca.fmax(ca.fabs((th[i] - th_prev[i]) / term.sample_time) - limit[i], 0.0)
                out = out + v * v
            return term.weight * out
        if isinstance(term, JointLimitPenalty):
            lo, hi = term.lower.tolist(), term.upper.tolist()
            out = 0
            for i in range(len(th)):
                over, under = ca.fmax(th[i] - hi[i], 0.0), ca.fmax(lo[i] - th[i], 0.0)
                out = out + (over * over + under * under)
            return term.weight * out
        if isinstance(term, ClearancePenalty):
            out = 0
            for di in dist:
                v = ca.fmax(term.d_safe - di, 0.0)
                out = out + v * v
            return term.weight * out
        if isinstance(term, PostureCost):
            if not term.active:
                return ca.SX(0.0)
            nom, w = term.nominal.tolist(), term.joint_weights.tolist()
            return term.weight * sum(w[i] * (th[i] - nom[i]) * (th[i] - nom[i]) for i in range(len(th)))
        raise TypeError(f"CasadiSolver: no CasADi form for {type(term).__name__}")  # pragma: no cover

    # ------------------------------------------------------------------ parameters
    def pack(self, problem: MPCProblem, model: JointMLPPredictor) -> np.ndarray:
        """p (B, n_params) float64 for the B problems of ``problem`` (float64, with their
        disturbance offsets) and the model's current weights (per-instance output layers map
        problem-major onto the batch, as :class:`JointMLPPredictor` does)."""
        B = problem.batch_size
        out = np.zeros((B, self.n_params))

        def put(name: str, value: torch.Tensor | np.ndarray | None, per_problem: bool = True) -> None:
            blk = self.blocks[name]
            if value is None or blk.size == 0:
                return
            v = value.detach().to(_F64).cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
            if per_problem:
                v = _rows(v, B).reshape(B, blk.size)
            else:
                v = np.broadcast_to(v.reshape(1, blk.size), (B, blk.size))
            out[:, blk.offset : blk.offset + blk.size] = v

        obs = problem.obstacles
        put("theta", problem.theta)
        put("theta_prev", problem.theta_prev)
        put("u_prev", problem.u_prev)
        put("desired", problem.desired)
        put("sphere_centers", obs.sphere_centers)
        if obs.sphere_radii is not None:
            radii = torch.as_tensor(obs.sphere_radii, dtype=_F64)
            put("sphere_radii", radii, per_problem=radii.dim() == 2)
        put("box_centers", obs.box_centers)
        if obs.box_half_extents is not None:
            he = obs.box_half_extents
            put("box_half_extents", he, per_problem=he.dim() == 3)
        with torch.no_grad():
            w_eff = model.W1.to(_F64) / model.in_scale.to(_F64).unsqueeze(1)  # (n, h, n_in)
            b_eff = model.b1.to(_F64) - (w_eff * model.in_offset.to(_F64).unsqueeze(1)).sum(-1)
        put("w_hidden", w_eff, per_problem=False)
        put("b_hidden", b_eff, per_problem=False)
        put("w_out", model.w_out)
        put("output_offset", problem.output_offset)
        put("input_offset", problem.input_offset)
        return out


def _rows(v: np.ndarray, batch: int) -> np.ndarray:
    """(R, ...) → (B, ...): R = 1 broadcasts, R = B as is, R dividing B repeats problem-major."""
    rows = v.shape[0]
    if rows == batch:
        return v
    if rows == 1:
        return np.broadcast_to(v, (batch, *v.shape[1:]))
    if batch % rows:
        raise ValueError(f"CasadiSolver: {rows} rows do not map onto a batch of {batch} problems")
    return np.repeat(v, batch // rows, axis=0)


# ----------------------------------------------------------------------------- the solver
@contextlib.contextmanager
def _quiet_stdout(active: bool) -> Iterator[None]:
    """Send the process's C-level stdout to /dev/null (qpOASES prints its licence banner on
    construction whatever its printLevel)."""
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@dataclass(frozen=True)
class CasadiOptions:
    """The options of :class:`CasadiSolver` (the ``solver.*`` keys of ``solver=casadi``; each
    field's range is its rule).

    method: ``"ipopt"`` or ``"sqpmethod"``.
    qpsol: sqpmethod's QP solver, ``"qpoases"`` or ``"osqp"``.
    max_iter: iteration cap per solve.
    tol: IPOPT ``tol`` (scaled NLP error); sqpmethod ``tol_du`` (and ``tol_pr``).
    acceptable_tol, acceptable_iter: IPOPT's early exit (``acceptable_*``).
    warm_start_multipliers: IPOPT: start from the previous solve's bound multipliers (shifted with
        the plan) when ``previous_plan`` is the plan this solver returned last.
    mu_init: IPOPT initial barrier parameter.
    convexify: sqpmethod's ``convexify_strategy`` for the exact, often indefinite Hessian
        (``"eigen-clip"``: eigenvalues clipped to a margin, a descent direction every time).
    max_line_search: sqpmethod's ``max_iter_ls`` (backtracking steps of its line search).
    options: extra ``nlpsol`` options (``{"ipopt.linear_solver": ...}``), merged last.
    """

    method: Annotated[str, Rule(lambda x: x in METHODS, f"one of {list(METHODS)}")] = "ipopt"
    qpsol: Annotated[str, Rule(lambda x: x in QP_SOLVERS, f"one of {list(QP_SOLVERS)}")] = "qpoases"
    max_iter: Annotated[int, int_ge(1)] = 100
    tol: Annotated[float, gt(0)] = 1e-8
    acceptable_tol: Annotated[float, gt(0)] = 1e-6
    acceptable_iter: Annotated[int, int_ge(1)] = 5
    warm_start_multipliers: bool = True
    mu_init: Annotated[float, gt(0)] = 1e-3
    convexify: Annotated[str, Rule(lambda x: x in CONVEXIFY, f"one of {list(CONVEXIFY)}")] = "eigen-clip"
    max_line_search: Annotated[int, int_ge(0)] = 20
    options: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        check_fields(self, "solver.")


class CasadiSolver(Solver):
    """NMPC solver over CasADi's ``nlpsol`` (IPOPT or ``sqpmethod``), rows one at a time.

    Args (besides :class:`~nnmpc.mpc.solvers.base.Solver`'s; ``multi_start`` defaults to 1, the
    warm start only; 2 adds the zero input, as :class:`~nnmpc.mpc.solvers.ProjectedNewton`):
        objective: the NMPC objective (a :class:`JointMLPPredictor` model and the cost terms of
            :mod:`nnmpc.mpc.costs`).
        settings: a :class:`CasadiOptions`, or its fields as keyword arguments (``method="sqpmethod"``).
    """

    name = "casadi"

    Options = CasadiOptions

    def __init__(self, objective: MPCObjective, u_max: float | Sequence[float] | torch.Tensor, multi_start: int = 1,
                 seed: int = 0, dtype: torch.dtype = torch.float64, settings: CasadiOptions | None = None,
                 **values: Any):
        if dtype != torch.float64:
            raise ValueError(f"solver.dtype={dtype!r} is invalid: allowed torch.float64 (CasADi computes in double)")
        super().__init__(objective, torch.as_tensor(u_max, dtype=torch.float64), multi_start, seed, dtype)
        opts = options_from(CasadiOptions, settings, values, "solver.")
        self.settings = opts
        method, qpsol = opts.method, opts.qpsol
        import_casadi()  # fail at construction, before a run starts, when casadi is missing
        for term_name, term in objective.cost.terms.items():  # and when a cost term has no CasADi form
            _term_signature(term_name, term)  # type: ignore[arg-type]
        self.name = f"casadi-{method}"
        self.method, self.qpsol = method, qpsol
        self.max_iter, self.tol = int(opts.max_iter), float(opts.tol)
        self.acceptable_tol, self.acceptable_iter = float(opts.acceptable_tol), int(opts.acceptable_iter)
        self.warm_start_multipliers = bool(opts.warm_start_multipliers)
        self.mu_init = float(opts.mu_init)
        self.convexify, self.max_line_search = str(opts.convexify), int(opts.max_line_search)
        self.options = dict(opts.options or {})
        self.build_time = 0.0  # s, the last build of a symbolic problem and its nlpsol
        self.builds = 0
        self.last_stats: list[dict[str, Any]] = []  # CasADi's stats of each row of the last solve
        self._cache: dict[tuple, tuple[CasadiNMPC, Any]] = {}
        self._last: tuple[torch.Tensor, np.ndarray] | None = None  # (plan, lam_x (B, d)) of the last solve
        self._lam0: np.ndarray | None = None  # (B, d) for the solve in progress
        self._rows: tuple[np.ndarray, np.ndarray] | None = None  # (f (R,), lam_x (R, d)) of the last optimize

    @property
    def bound(self) -> np.ndarray:
        """u_max (n,) as float64 numpy."""
        return self.u_max.detach().cpu().numpy().astype(np.float64)

    # ------------------------------------------------------------------ building
    def nlpsol_options(self) -> dict[str, Any]:
        """The ``nlpsol`` options of this solver (real-time settings; see conf/solver/casadi.yaml)."""
        opts: dict[str, Any] = {"print_time": False, "record_time": True, "error_on_fail": False}
        if self.method == "ipopt":
            opts.update({
                "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": self.max_iter,
                "ipopt.tol": self.tol, "ipopt.acceptable_tol": self.acceptable_tol,
                "ipopt.acceptable_iter": self.acceptable_iter, "ipopt.mu_init": self.mu_init,
                "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6, "ipopt.hessian_approximation": "exact",
            })
        else:
            qp_opts: dict[str, Any] = {"error_on_fail": False}
            if self.qpsol == "qpoases":
                qp_opts.update({"printLevel": "none", "sparse": False})
            else:
                qp_opts.update({"verbose": False, "osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                                                           "max_iter": 10000, "polishing": False}})
            opts.update({
                "qpsol": self.qpsol, "qpsol_options": qp_opts, "max_iter": self.max_iter,
                "tol_du": self.tol, "tol_pr": self.tol, "hessian_approximation": "exact",
                "convexify_strategy": self.convexify, "max_iter_ls": self.max_line_search,
                # the Jacobi eigensolver of the convexification needs more sweeps than its
                # default 50 at N_C·n = 40 (it fails the solve silently otherwise)
                "max_iter_eig": 20000,
                "print_header": False, "print_iteration": False, "print_status": False,
            })
        opts.update(self.options)
        return opts

    def symbolic(self, problem: MPCProblem) -> tuple[CasadiNMPC, Any]:
        """The (cached) symbolic problem and ``nlpsol`` for ``problem``'s obstacle layout."""
        ca = import_casadi()
        obs = problem.obstacles
        S = 0 if obs.sphere_centers is None else obs.sphere_centers.shape[2]
        K = 0 if obs.box_centers is None else obs.box_centers.shape[1]
        key = layout_key(self.objective, S, K)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        t0 = time.perf_counter()
        nmpc = CasadiNMPC(self.objective, self.bound, S, K)
        nlp = {"x": nmpc.x, "p": nmpc.p, "f": nmpc.total}
        with _quiet_stdout(self.method == "sqpmethod" and self.qpsol == "qpoases"):
            solver = ca.nlpsol("nnmpc_" + self.method, self.method, nlp, self.nlpsol_options())
        self.build_time = time.perf_counter() - t0
        self.builds += 1
        log.info("casadi: built %s for S=%d, K=%d, N_P=%d, N_C=%d in %.2f s", self.method, S, K,
                 nmpc.n_p, nmpc.n_c, self.build_time)
        self._cache[key] = (nmpc, solver)
        return nmpc, solver

    # ------------------------------------------------------------------ evaluation (tests, checks)
    def casadi_objective(self, problem: MPCProblem, plan: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """J (B,) and the terms {name: (B, N_P)} of the CasADi expressions at ``plan`` (B, N_C, n),
        for comparing with :class:`MPCObjective`."""
        problem = problem.to(dtype=_F64)
        nmpc, _ = self.symbolic(problem)
        params = nmpc.pack(problem, self.objective.model)  # type: ignore[arg-type]
        x = (plan.detach().to(_F64).cpu().numpy() / self.bound).reshape(plan.shape[0], -1)
        totals, terms = [], []
        for b in range(plan.shape[0]):
            j, t = nmpc.function(x[b], params[b])
            totals.append(float(j))
            terms.append(np.asarray(t))
        tt = torch.tensor(np.stack(terms), dtype=_F64)
        return torch.tensor(totals, dtype=_F64), {k: tt[:, :, i] for i, k in enumerate(nmpc.names)}

    def casadi_gradient(self, problem: MPCProblem, plan: torch.Tensor) -> torch.Tensor:
        """dJ/du (B, N_C, n) of the CasADi expressions at ``plan`` (B, N_C, n)."""
        problem = problem.to(dtype=_F64)
        nmpc, _ = self.symbolic(problem)
        params = nmpc.pack(problem, self.objective.model)  # type: ignore[arg-type]
        x = (plan.detach().to(_F64).cpu().numpy() / self.bound).reshape(plan.shape[0], -1)
        g = np.stack([np.asarray(nmpc.gradient(x[b], params[b])).ravel() for b in range(plan.shape[0])])
        return torch.tensor(g.reshape(plan.shape) / self.bound, dtype=_F64)

    # ------------------------------------------------------------------ solving
    def warm_multipliers(self, previous_plan: torch.Tensor | None, batch: int) -> np.ndarray:
        """IPOPT's bound multipliers (B, d) to start from: those of the last solve, shifted like
        the plan, when ``previous_plan`` is that solve's plan; zeros otherwise."""
        d = self.n_decision
        if not (self.warm_start_multipliers and self.method == "ipopt") or self._last is None or previous_plan is None:
            return np.zeros((batch, d))
        plan, lam = self._last
        if plan.shape != previous_plan.shape or not torch.equal(plan, previous_plan.detach().to(plan.dtype)):
            return np.zeros((batch, d))
        lam = lam.reshape(batch, -1, self.objective.n_joints)
        if lam.shape[1] > 1:
            lam = np.concatenate([lam[:, 1:], lam[:, -1:]], 1)
        return lam.reshape(batch, d)

    def solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None = None) -> SolveResult:
        """Solve B problems (each start of each problem one IPOPT/SQP call); the contract of
        :meth:`Solver.solve`. The first call for a new layout builds the symbolic problem
        (:attr:`build_time`, included in that call's ``solve_time``, as the compiled Newton
        solver's first call includes its compilation)."""
        batch = problem.batch_size
        self._lam0 = self.warm_multipliers(previous_plan, batch)
        try:
            result = super().solve(problem, previous_plan)
        finally:
            self._lam0 = None
        lam = np.zeros((batch, self.n_decision))
        if self._rows is not None:
            f, lam_rows = self._rows
            s = self.multi_start
            best = np.argmin(np.where(np.isfinite(f), f, np.inf).reshape(batch, s), 1) + np.arange(batch) * s
            lam = np.where(result.fallback.cpu().numpy()[:, None], 0.0, lam_rows[best])
        self._last = (result.plan.detach().clone(), lam)
        return result

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        """IPOPT or sqpmethod on each of the R rows from z0 (R, d) (R = B·S, problem-major)."""
        nmpc, solver = self.symbolic(problem)
        rows, d = z0.shape
        s = self.multi_start
        params = nmpc.pack(problem, self.objective.model)  # type: ignore[arg-type]
        x0 = z0.detach().cpu().numpy().astype(np.float64)
        lam0 = self._lam0 if self._lam0 is not None else np.zeros((rows // s, d))
        z = np.full((rows, d), np.nan)
        f = np.full(rows, np.inf)
        lams = np.zeros((rows, d))
        iters = torch.zeros(rows, dtype=torch.long)
        conv = torch.zeros(rows, dtype=torch.bool)
        self.last_stats = []
        for r in range(rows):
            if not np.isfinite(params[r]).all():
                continue  # a poisoned problem: a NaN row, and the base class falls back
            xs0 = x0[r]
            f0 = float(nmpc.function(xs0, params[r])[0])
            counter[0] += 1
            if not math.isfinite(f0):  # a start the model cannot evaluate: start at zero input
                xs0 = np.zeros(d)
                f0 = float(nmpc.function(xs0, params[r])[0])
                counter[0] += 1
                if not math.isfinite(f0):
                    continue
            start_lam = lam0[r // s] if r % s == 0 else np.zeros(d)
            try:
                res = solver(x0=xs0, p=params[r], lbx=-1.0, ubx=1.0, lam_x0=start_lam)
            except RuntimeError as exc:  # pragma: no cover - depends on casadi's failure modes
                log.warning("%s: row %d failed: %s", self.name, r, exc)
                continue
            try:
                stats = solver.stats()
            except RuntimeError:  # casadi 3.8 sqpmethod: no stats after some QP failures
                stats = {}
            self.last_stats.append(stats)
            counter[0] += int(stats.get("n_call_nlp_f", stats.get("n_call_nlp_fg", 0)))
            iters[r] = int(stats.get("iter_count", 0))
            x = np.clip(np.asarray(res["x"]).ravel(), -1.0, 1.0)
            fx = float(res["f"])
            if math.isfinite(fx) and np.isfinite(x).all() and fx <= f0:
                z[r], f[r], lams[r] = x, fx, np.asarray(res["lam_x"]).ravel()
                conv[r] = bool(stats.get("success", False))
            else:  # never worse than the start
                z[r], f[r] = xs0, f0
        self._rows = (f, lams)
        dev = z0.device
        return Optimum(torch.tensor(z, dtype=_F64, device=dev), torch.tensor(f, dtype=_F64, device=dev), iters, conv)
