"""The NMPC problem as CasADi functions for generated C: the cost with its Gauss–Newton
derivatives, the predicted fields, and the capsule axes (docs/model.md#nmpc, docs/model.md#codegen).

Built on :class:`~nnmpc.mpc.solvers.casadi_nlp.CasadiNMPC` (the same symbolic rollout, kinematics,
distances and cost terms, tested against the torch objective), with the decision vector
x = u / u_max (d = N_C·n, step-major) and the parameter vector p of
:meth:`CasadiNMPC.pack <nnmpc.mpc.solvers.casadi_nlp.CasadiNMPC.pack>` (the problem data, the
hidden layers, the adapted output layers and the offsets: adaptation never rebuilds them).

- ``nnmpc_der(x, p, t) -> (J, ∇_F J, J_F, H_F)``: the cost J of eq. [4] with its penalties, its
  gradient in the predicted fields F (joint angles, EE positions, capsule–obstacle distances), their
  Jacobian J_F (F, d) in x (dense, column-major) and the cost's Hessian H_F in F (the nonzeros of
  :attr:`GaussNewtonFunctions.curvature_pattern`; exact for every term but the tracking term,
  whose curvature is that of its quadratic majorizer, as :meth:`TrackingCost.second_order
  <nnmpc.mpc.costs.TrackingCost.second_order>`). The C loop forms the exact gradient
  g = J_Fᵀ ∇_F J and the generalized Gauss–Newton Hessian H = J_Fᵀ H_F J_F of
  :meth:`MPCObjective.second_order <nnmpc.mpc.objective.MPCObjective.second_order>` (PSD),
  skipping the entries of H_F that are zero at run time (inactive penalties).
- ``nnmpc_fields(x, p, t) -> (θ̂ (N_P·n), ee (N_P·3), distances (N_P·C·M), terms (n_terms·N_P))``,
  step-major; the terms term-major.
- ``nnmpc_segments(x, p) -> (N_P·C·6)``: the capsule axes' end points a, b per step and capsule.

The capsule–box distances read their segment parameters from the input t (:attr:`CasadiNMPC.HELD_PER_PAIR
<nnmpc.mpc.solvers.casadi_nlp.CasadiNMPC.HELD_PER_PAIR>` per step, capsule and box: the
minimiser of :func:`~nnmpc.mpc.solvers.casadi_nlp.segment_box_t`, and where it is the crossing of
two envelope lines of the penetrating case, those two lines), which the C loop computes from
``nnmpc_segments`` (``pgn_loop.c``, with branches: the penetrating case's 17 candidates only where a
segment meets the box). The derivatives are taken with t held, as the torch code detaches it (by
the envelope theorem the same first derivatives, from a smaller graph), the crossing recomputed
from the segment where there is one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nnmpc.mpc.costs import TrackingCost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.solvers.casadi_nlp import CasadiNMPC, import_casadi

__all__ = ["GaussNewtonFunctions"]


def _tracking_curvature(ca: Any, term: TrackingCost, ee: Any, desired: Any) -> Any:
    """The 3×3 curvature w₁ I + (w₁/s) e eᵀ of the tracking term in the EE position at one step
    (w₁ = φ'/s, zero where D_P is clamped; :meth:`TrackingCost.second_order`)."""
    e = ee - desired
    s = ca.sqrt(ca.dot(e, e) + term.epsilon**2)
    dist = s - term.epsilon if term.epsilon else s
    inside = ca.logic_and(dist >= term.d_min, dist <= term.d_max)
    k = term.scale * term.offset
    dc = ca.fmin(ca.fmax(dist, term.d_min), term.d_max)
    value = k * ca.expm1(dc - term.d_min if term.d_min else dc)
    s = ca.fmax(s, np.finfo(np.float64).tiny)
    w1 = ca.if_else(inside, (value + k) / s, 0.0)
    return w1 * ca.SX.eye(3) + (w1 / s) * ca.mtimes(e, e.T)


class GaussNewtonFunctions:
    """``nnmpc_der``, ``nnmpc_fields`` and ``nnmpc_segments`` (module docstring) for one layout.

    Args:
        objective: the NMPC objective (a :class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor`
            model and the cost terms :class:`~nnmpc.mpc.solvers.casadi_nlp.CasadiNMPC` poses;
            anything else raises ``TypeError``).
        u_max: (n,) input bounds.
        n_spheres, n_boxes: the obstacle layout S, K.

    Attributes:
        nmpc: the symbolic problem (its :meth:`~CasadiNMPC.pack` gives p).
        functions: the three CasADi functions, in that order.
        n_decision, n_params: d and the length of p.
        n_fields: sizes of the four outputs of ``nnmpc_fields``.
    """

    def __init__(self, objective: MPCObjective, u_max: np.ndarray, n_spheres: int, n_boxes: int):
        ca = import_casadi()
        nmpc = CasadiNMPC(objective, u_max, n_spheres, n_boxes, detach_segment=True)
        self.nmpc = nmpc
        n, n_p = nmpc.n, nmpc.n_p
        x, p = nmpc.x, nmpc.p
        fields = [v for step in nmpc.thetas for v in step] + [v for step in nmpc.ees for v in step]
        fields += [v for step in nmpc.dists for v in step]
        field_vec = ca.vertcat(*fields)
        sym = ca.SX.sym("F", field_vec.shape[0])
        n_cm = len(nmpc.dists[0]) if nmpc.dists else 0
        th = [[sym[j * n + i] for i in range(n)] for j in range(n_p)]
        ee_off, d_off = n_p * n, n_p * (n + 3)
        ee = [[sym[ee_off + 3 * j + i] for i in range(3)] for j in range(n_p)]
        dist = [[sym[d_off + n_cm * j + c] for c in range(n_cm)] for j in range(n_p)]
        theta_now = list(nmpc._take("theta"))
        desired = nmpc._take("desired")
        cost, other = ca.SX(0), ca.SX(0)
        curv = ca.SX(field_vec.shape[0], field_vec.shape[0])
        for term in objective.cost.terms.values():
            for j in range(n_p):
                prev = theta_now if j == 0 else th[j - 1]
                c = nmpc._term(ca, term, th[j], prev, ee[j], desired[j], dist[j])  # type: ignore[arg-type]
                cost = cost + c
                if isinstance(term, TrackingCost):
                    block = _tracking_curvature(ca, term, ca.vertcat(*ee[j]), ca.vertcat(*desired[j]))
                    curv[ee_off + 3 * j: ee_off + 3 * j + 3, ee_off + 3 * j: ee_off + 3 * j + 3] += block
                else:
                    other = other + c
        curv = curv + ca.hessian(other, sym)[0]
        in_fields = ca.Function("nnmpc_field_cost", [sym, p], [cost, ca.gradient(cost, sym), curv])
        c_val, c_grad, c_curv = in_fields(field_vec, p)
        jac = ca.jacobian(field_vec, x)
        #: the structure of H_F (CCS column starts and rows), for the C loop's product J_Fᵀ H_F J_F
        pattern = c_curv.sparsity()
        self.curvature_pattern = ([int(i) for i in pattern.colind()], [int(i) for i in pattern.row()])
        self.n_field_values = int(field_vec.shape[0])
        terms = ca.vec(nmpc.terms)  # column-major (N_P, n_terms): term-major
        held = ca.vertcat(*nmpc.segment_t) if nmpc.segment_t else ca.SX(0, 1)
        self.functions = [
            ca.Function("nnmpc_der", [x, p, held], [c_val, ca.densify(c_grad), ca.densify(jac), c_curv]),
            ca.Function("nnmpc_fields", [x, p, held], [ca.vertcat(*fields[: n_p * n]),
                                                       ca.vertcat(*fields[n_p * n: n_p * (n + 3)]),
                                                       ca.vertcat(*fields[n_p * (n + 3):]) if n_cm else ca.SX(0, 1),
                                                       ca.densify(terms)]),
            ca.Function("nnmpc_segments", [x, p], [ca.vertcat(*[v for ends in nmpc.segment_ends for v in ends])]),
        ]
        #: t(x, p): the minimisers the C loop computes, symbolic (a reference for tests)
        self.segment_parameters = ca.Function("nnmpc_t", [x, p], [ca.vertcat(*nmpc._segment_t_expr)
                                                                 if nmpc.segment_t else ca.SX(0, 1)])
        self.n_boxes = int(n_boxes)
        self.n_decision = nmpc.n_c * n
        self.n_params = nmpc.n_params
        self.n_fields = (n_p * n, n_p * 3, n_p * n_cm, n_p * len(nmpc.names))
        self.n_pairs = n_cm

    def gauss_newton(self, x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """J, g (d,) and H (d, d) at x (d,) for parameters p, through CasADi's own evaluation with
        the exact minimisers held (a reference for the compiled loop except at the crossings of the
        penetrating case, whose lines only the C loop picks)."""
        held = self.segment_parameters(x, p)
        j, c_grad, jac, c_curv = self.functions[0](x, p, held)
        jac, c_grad, c_curv = np.asarray(jac), np.asarray(c_grad).ravel(), np.asarray(c_curv)
        hess = jac.T @ c_curv @ jac
        return float(j), jac.T @ c_grad, 0.5 * (hess + hess.T)

