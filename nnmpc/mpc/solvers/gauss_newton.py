"""Projected Gauss–Newton with analytic forward-mode derivatives (``solver=pgn``, the default).

On x = u / u_max ∈ [−1, 1]^d, d = N_C·n (the box is the bound [5]; every iterate and every
candidate is clipped onto it, so u never leaves it). Each evaluation returns the cost, its exact
gradient and a Gauss–Newton curvature together, in forward mode and without autograd
(:meth:`~nnmpc.mpc.objective.MPCObjective.second_order`: the model's tangents, the arm's
geometric Jacobian, the distances' closest-point derivatives and each cost term's closed form;
the tracking term's curvature is that of its quadratic majorizer, see
:meth:`~nnmpc.mpc.costs.TrackingCost.second_order`).

An iteration (all R rows at once, per-row state):

1. free set (Bertsekas): a coordinate at a bound whose gradient points outward is fixed;
2. the model on the free set, eigendecomposed: H_f = V diag(λ) Vᵀ, curvature |λ| with a floor;
3. K Levenberg–Marquardt candidates x_k = clip(x − V (Vᵀg_f / (|λ| + μ_k))), μ_k = μ·factor_k
   (``damping_factors``), evaluated in one batched call with their own derivatives;
4. the best candidate that lowers J by at least 1e-4 of the model's predicted decrease is taken,
   with the value, gradient and curvature already evaluated at it (no second evaluation); μ
   follows the winner (halved when the model predicted well, doubled when poorly); with no
   winner μ grows ×4 beyond the largest tried.

A row stops when its Newton decrement ½ g_fᵀ H_f⁻¹ g_f is below ``tol``·(1 + |J|), its free
gradient below ``gtol``, or μ beyond 1e12 (no descent left); the loop stops when every row has,
or after ``max_iter`` iterations (the default 4 is the real-time iteration regime: from the
shifted previous plan a few steps reach the optimum to about 1e-6 in the median, and the next
sample continues from there). Quality check: after those, rows whose decrement is still above
``extra_tol``·(1 + |J|) (the problem changed a lot, e.g. a payload just came on) go on for up to
``extra_iter`` more iterations; the others stop there. The first damping is μ = ``initial_damping``·|λ|_max: a
conservative first step, which also keeps the closed loop's posture (the arm is redundant,
docs/model.md#gap-redundancy) close to the warm start's. The result reuses the evaluation of the accepted point (no
final evaluation). Solves run under ``torch.inference_mode``.

Large batches (more than :attr:`ProjectedGaussNewton.JET_ROWS` candidate rows) evaluate the
candidates' values only and the derivatives at the accepted points, and every evaluation in
blocks of :attr:`ProjectedGaussNewton.BLOCK_ROWS` rows (less work per row, tensors that stay in
cache); both schedules take the same iterates (the model's values do not depend on whether
derivatives are formed with them, nor on the other rows of a block). Models with per-robot
instances (a campaign) are told which robot each row of a block or subset belongs to
(``instance_rows``); one without that hook is evaluated whole, with every candidate's derivatives.

Shapes: R rows (problems × starts), d decision variables, K candidates per row.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import torch

from nnmpc.mpc.objective import Evaluation, MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Prediction
from nnmpc.mpc.solvers.base import Optimum, Solver, decision_tolerance, first_best
from nnmpc.params import Rule, check_fields, ge, gt, int_ge, is_number, options_from

__all__ = ["GaussNewtonOptions", "ProjectedGaussNewton"]

_EDGE = 1.0 - 1e-12
_MU_MAX = 1e12
#: per-row solver state, see :meth:`ProjectedGaussNewton.iteration`
State = tuple[torch.Tensor, ...]


def concat_evaluations(evaluations: Sequence[Evaluation]) -> Evaluation:
    """One :class:`Evaluation` of the rows of several (same terms, concatenated in order)."""
    if len(evaluations) == 1:
        return evaluations[0]
    first = evaluations[0]
    pred = Prediction(*(torch.cat([getattr(e.prediction, f) for e in evaluations])
                        for f in first.prediction.__dataclass_fields__))
    terms = {k: torch.cat([e.terms[k] for e in evaluations]) for k in first.terms}
    return Evaluation(torch.cat([e.total for e in evaluations]), terms, pred)


def select_evaluation(ev: Evaluation, index: torch.Tensor) -> Evaluation:
    """Rows ``index`` (long) of an evaluation."""
    return Evaluation(ev.total[index], {k: v[index] for k, v in ev.terms.items()}, ev.prediction.select(index))


def _factors_ok(factors: Any) -> bool:
    """A non-empty list of finite factors >= 0."""
    return (isinstance(factors, Sequence) and not isinstance(factors, str) and len(factors) > 0
            and all(is_number(f) and f >= 0 for f in factors))


@dataclass(frozen=True)
class GaussNewtonOptions:
    """The iteration options of :class:`ProjectedGaussNewton` (the ``solver.*`` keys of
    ``solver=pgn``; each field's range is its rule).

    max_iter: iteration cap (one batched evaluation each).
    tol: relative Newton-decrement tolerance.
    gtol: free-gradient tolerance (∞-norm, x units).
    initial_damping: μ of the first iteration, relative to the largest curvature |λ|.
    damping_factors: the K damping values μ·factor tried per iteration (one batched call);
        0 is the undamped Gauss–Newton step.
    curvature_floor: eigenvalue floor of the model, relative to the largest |λ|.
    candidate_derivatives: evaluate every candidate with its derivatives (one batched call per
        iteration, best while per-op overhead dominates), or the candidates' values only and the
        derivatives at the accepted points (less work per row: large batches). None: the former
        up to :attr:`ProjectedGaussNewton.JET_ROWS` candidate rows, else the latter.
    extra_iter, extra_tol: the quality check (module docstring): up to ``extra_iter`` more
        iterations for the best start of a problem whose decrement is still above
        ``extra_tol``·(1 + |J|) after ``max_iter``.
    """

    max_iter: Annotated[int, int_ge(0)] = 4
    tol: Annotated[float, ge(0)] = 1e-7
    gtol: Annotated[float, ge(0)] = 1e-6
    initial_damping: Annotated[float, gt(0)] = 1.0
    damping_factors: Annotated[Sequence[float], Rule(_factors_ok, "finite factors >= 0")] = (
        0.0, 0.1, 1.0, 10.0, 100.0)
    curvature_floor: float = 1e-6
    candidate_derivatives: bool | None = None
    extra_iter: Annotated[int, int_ge(0)] = 4
    extra_tol: Annotated[float, ge(0)] = 1e-3

    def __post_init__(self) -> None:
        check_fields(self, "solver.")


class ProjectedGaussNewton(Solver):
    """Projected Gauss–Newton / Levenberg–Marquardt on the input box (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.Solver`'s; ``multi_start`` defaults to 2:
    the warm start and zero input):
        options: a :class:`GaussNewtonOptions`, or its fields as keyword arguments
            (``max_iter=8``).
    """

    #: candidate rows (R·K) up to which ``candidate_derivatives=None`` evaluates derivatives at
    #: every candidate
    JET_ROWS = 256
    #: rows per block of one evaluation call (large batches are evaluated in blocks that stay
    #: in cache: about twice as fast from a few thousand rows on)
    BLOCK_ROWS = 256

    name = "pgn"
    inference_mode = True
    Options = GaussNewtonOptions
    _factors: torch.Tensor

    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, options: GaussNewtonOptions | None = None, **values: Any):
        super().__init__(objective, u_max, multi_start, seed, dtype)
        opts = options_from(GaussNewtonOptions, options, values, "solver.")
        self.options = opts
        self.max_iter, self.extra_iter, self.extra_tol = int(opts.max_iter), int(opts.extra_iter), float(opts.extra_tol)
        self.tol, self.gtol = float(opts.tol), float(opts.gtol)
        self.initial_damping, self.curvature_floor = float(opts.initial_damping), float(opts.curvature_floor)
        self.candidate_derivatives = opts.candidate_derivatives
        factors = sorted(float(f) for f in opts.damping_factors)
        self.register_buffer("_factors", torch.tensor(factors, dtype=dtype), persistent=False)

    def plan_tangent(self) -> torch.Tensor:
        """∂plan/∂x (1, N_C, n, d) = u_max on the diagonal (x inside the box)."""
        n_c, n = self.objective.control_horizon, self.objective.n_joints
        eye = torch.eye(n_c * n, dtype=self.u_max.dtype, device=self.u_max.device)
        return (eye * self.u_max.repeat(n_c)[:, None]).view(1, n_c, n, n_c * n)

    # ------------------------------------------------------------------ evaluations
    def _per_robot(self) -> int:
        """The model's per-robot instances (1: one model for all rows)."""
        return int(getattr(self.objective.model, "n_instances", 1))

    def _slices_rows(self) -> bool:
        """Whether any block or subset of rows can be evaluated: one model for all rows, or
        per-robot instances that a block can select (``instance_rows``)."""
        return self._per_robot() == 1 or hasattr(self.objective.model, "instance_rows")

    def _blocks(self, rows: int) -> list[slice]:
        """Row blocks of at most :attr:`BLOCK_ROWS` (eager; one block when traced, and for models
        whose per-robot instances cannot be selected per block)."""
        if torch.compiler.is_compiling() or rows <= self.BLOCK_ROWS or not self._slices_rows():
            return [slice(0, rows)]
        return [slice(i, min(i + self.BLOCK_ROWS, rows)) for i in range(0, rows, self.BLOCK_ROWS)]

    def _robots(self, rows: torch.Tensor | slice, total: int) -> contextlib.AbstractContextManager:
        """Within: the model maps ``rows`` (of ``total`` problem-major rows) to their robots'
        instances; a no-op for one model, or for all rows at once."""
        inst = self._per_robot()
        if inst == 1 or (isinstance(rows, slice) and rows == slice(0, total)):
            return contextlib.nullcontext()
        index = torch.arange(total, device=self.u_max.device)[rows] if isinstance(rows, slice) else rows
        return self.objective.model.instance_rows(index // (total // inst))  # type: ignore[operator]

    def values(self, problem: MPCProblem, x: torch.Tensor) -> Evaluation:
        """The objective at x (R, d), no derivatives, in row blocks."""
        blocks, total = self._blocks(x.shape[0]), x.shape[0]
        with torch.no_grad():  # the model's adaptable weights require grad
            if len(blocks) == 1:
                return self.objective(problem, self.to_plan(x))
            parts = []
            for b in blocks:
                with self._robots(b, total):
                    parts.append(self.objective(problem.select(b), self.to_plan(x[b])))
            return concat_evaluations(parts)

    def derivatives(self, problem: MPCProblem, x: torch.Tensor, seed: torch.Tensor,
                    rows: torch.Tensor | None = None, total: int = 0) -> tuple[Evaluation, torch.Tensor, torch.Tensor]:
        """Evaluation, gradient (R, d) and Gauss–Newton Hessian (R, d, d) at x (R, d), in row
        blocks (large batches stay in cache). ``rows`` (R,): which of ``total`` problem-major
        rows these are (a subset, for the per-robot instances); None: all of them."""
        blocks = self._blocks(x.shape[0])
        total = total or x.shape[0]
        parts = []
        for b in blocks:
            with self._robots(b if rows is None else rows[b], total):
                parts.append(self.objective.second_order(problem if len(blocks) == 1 else problem.select(b),
                                                         self.to_plan(x[b]), seed))
        if len(parts) == 1:
            return parts[0]
        return (concat_evaluations([p[0] for p in parts]), torch.cat([p[1] for p in parts]),
                torch.cat([p[2] for p in parts]))

    # ------------------------------------------------------------------ one iteration
    def iteration(self, state: State, problem: MPCProblem, seed: torch.Tensor,
                  rows: MPCProblem | None = None) -> tuple[State, Evaluation]:
        """One iteration of every row (frozen rows keep their state); ``problem`` holds each row's
        problem K times (row-major: row i's candidates are rows i·K … i·K + K − 1). Returns the
        new state and the evaluation of the R·K candidates. Shapes as in the module docstring;
        the state is (x, f, g, H, μ, active, converged, iterations, accepted candidate row or
        −1). A row with f = +inf has not been evaluated: its candidates are x itself, and the
        call evaluates it (so one graph also makes the first evaluation, see
        :class:`~nnmpc.mpc.solvers.compiled_gauss_newton.CompiledProjectedGaussNewton`); μ = NaN
        is set from the model's curvature at the next iteration. With ``rows`` (each row's problem
        once) the candidates are evaluated without derivatives and the accepted points with them
        (eager only)."""
        x, f, g, hess, mu, active, converged, iterations, _ = state
        r, d = x.shape
        k = self._factors.shape[0]
        evaluated = torch.isfinite(f)  # f = +inf: x not evaluated yet (its candidates are x itself)
        # 1.-2. free set, model on it, stop test
        gf, vec, curv, gt, decrement, top = self.model(x, g, hess)
        done = ((decrement <= self.tol * (1.0 + f.abs())) | (gf.abs().amax(-1) <= self.gtol)) & evaluated
        converged = converged | (active & done)
        active = active & ~converged
        # 3. K damped candidates, evaluated with their derivatives
        mu = torch.where(torch.isnan(mu), self.initial_damping * top.squeeze(-1), mu)  # first: relative
        mus = mu.unsqueeze(-1) * self._factors  # (R, K)
        steps = (gt.unsqueeze(-2) / (curv.unsqueeze(-2) + mus.unsqueeze(-1))) @ vec.transpose(-1, -2)
        cand = torch.where(active[:, None, None], (x.unsqueeze(-2) - steps).clamp(-1.0, 1.0), x.unsqueeze(-2))
        if rows is None:
            ev, gc, hc = self.derivatives(problem, cand.view(r * k, d), seed)
            fc = ev.total.view(r, k)
            finite = torch.isfinite(fc + gc.sum(-1).view(r, k) + hc.sum((-1, -2)).view(r, k))
        else:
            ev = self.values(problem, cand.view(r * k, d))
            fc = ev.total.view(r, k)
            finite = torch.isfinite(fc)
        # 4. ratio test against the model's predicted decrease; damping follows the winner
        step = cand - x.unsqueeze(-2)
        st = step @ vec
        pred = -((step @ gf.unsqueeze(-1)).squeeze(-1) + 0.5 * ((st * st) @ curv.unsqueeze(-1)).squeeze(-1))
        ratio = (f.unsqueeze(-1) - fc) / pred.clamp_min(1e-300)
        margin = decision_tolerance(f)  # decreases within round-off are no decrease
        good = finite & (ratio > 1e-4) & (fc < (f - margin).unsqueeze(-1))
        best = first_best(fc.masked_fill(~good, math.inf), margin)
        pick = torch.arange(r, device=x.device) * k + best  # candidate row
        acc = active & good.view(-1)[pick]
        r_best = ratio.view(-1)[pick]
        grow = torch.where(r_best > 0.75, 0.5, torch.where(r_best < 0.25, 2.0, 1.0))
        won = torch.maximum(mu * self._factors[best] * grow, 1e-3 * self.initial_damping * top.squeeze(-1))
        mu = torch.where(acc, won, torch.where(active, 4.0 * mu * self._factors[-1], mu))
        mu = torch.where(evaluated, mu, math.nan)  # no model yet: μ is set at the next iteration
        a1 = acc.unsqueeze(-1)
        x = torch.where(a1, cand.view(r * k, d)[pick], x)
        f = torch.where(acc, fc.view(-1)[pick], f)
        if rows is None:
            g = torch.where(a1, gc[pick], g)
            hess = torch.where(a1.unsqueeze(-1), hc[pick], hess)
        elif bool(acc.any()):
            taken = acc.nonzero().squeeze(-1)
            _, g_new, h_new = self.derivatives(rows.select(taken), x[taken], seed, taken, r)
            ok = torch.isfinite(g_new.sum(-1) + h_new.sum((-1, -2)))
            acc = acc.index_put((taken,), ok)  # a point without finite derivatives is not taken
            taken, g_new, h_new = taken[ok], g_new[ok], h_new[ok]
            x = torch.where(acc.unsqueeze(-1), x, state[0])
            f = torch.where(acc, f, state[1])
            g = g.index_put((taken,), g_new)
            hess = hess.index_put((taken,), h_new)
        iterations = iterations + (active & evaluated).long()
        converged = converged | (active & ~acc & (mu > _MU_MAX * top.squeeze(-1)))
        active = active & ~converged
        return (x, f, g, hess, mu, active, converged, iterations, torch.where(acc, pick, -1)), ev

    def model(self, x: torch.Tensor, g: torch.Tensor, hess: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The free-set model at x (R, d): free gradient gf (R, d), eigenvectors (R, d, d),
        curvature |λ| + floor (R, d), gf in the eigenbasis (R, d), the Newton decrement
        ½ g_fᵀ H_f⁻¹ g_f (R,) and the largest |λ| (R, 1)."""
        free = (~((x.abs() >= _EDGE) & (x * g < 0))).to(x.dtype)
        gf = g * free
        hf = torch.diag_embed(1.0 - free).addcmul_(hess, free.unsqueeze(-1) * free.unsqueeze(-2))
        lam, vec = torch.linalg.eigh(hf)
        lam = lam.abs()
        top = lam.amax(-1, keepdim=True)
        curv = lam + self.curvature_floor * (1.0 + top)
        gt = (gf.unsqueeze(-2) @ vec).squeeze(-2)
        decrement = 0.5 * (gt * gt / curv).sum(-1)
        return gf, vec, curv, gt, decrement, top

    def quality_check(self, state: State) -> State:
        """After ``max_iter`` iterations: only the rows whose Newton decrement is still above
        ``extra_tol``·(1 + |J|) and that are their problem's best start so far stay active (for up
        to ``extra_iter`` more); rows are problem-major, ``multi_start`` per problem."""
        x, f, g, hess = state[:4]
        decrement = self.model(x, g, hess)[4]
        far = decrement > self.extra_tol * (1.0 + f.abs())
        per_problem = f.view(-1, self.multi_start)
        low = per_problem.amin(-1, keepdim=True)
        best = (per_problem <= low + decision_tolerance(low)).reshape(-1)
        return (*state[:5], state[5] & far & best, *state[6:])

    # ------------------------------------------------------------------ the loop
    def first_evaluation(self, problem: MPCProblem, x: torch.Tensor, seed: torch.Tensor
                         ) -> tuple[State, list[Evaluation], torch.Tensor]:
        """The starting state at x (R, d): rows the model cannot evaluate restart at zero input
        (then stay frozen if that fails too). Returns the state, the evaluations made and the
        (R,) index of each row's evaluation in their concatenation."""
        r = x.shape[0]
        ev, g, hess = self.derivatives(problem, x, seed)
        evaluations = [ev]
        f = ev.total
        ok = torch.isfinite(f + g.sum(-1) + hess.sum((-1, -2)))
        src = torch.arange(r, device=x.device)
        if not bool(ok.all()):
            x = torch.where(ok[:, None], x, torch.zeros_like(x))
            ev2, g2, h2 = self.derivatives(problem, x, seed)
            evaluations.append(ev2)
            f, g = torch.where(ok, f, ev2.total), torch.where(ok[:, None], g, g2)
            hess = torch.where(ok[:, None, None], hess, h2)
            src = torch.where(ok, src, src + r)
            ok = torch.isfinite(f + g.sum(-1) + hess.sum((-1, -2)))
        g = torch.where(ok[:, None], g, torch.zeros_like(g))
        hess = torch.where(ok[:, None, None], hess, torch.zeros_like(hess))
        mu = torch.full_like(f, math.nan)  # set at the first iteration, relative to the curvature
        iterations = torch.zeros(r, dtype=torch.long, device=x.device)
        state = (x, f, g, hess, mu, ok.clone(), ~ok, iterations, src)
        return state, evaluations, src

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        seed = self.plan_tangent()
        k = self._factors.shape[0]
        state, evaluations, src = self.first_evaluation(problem, z0.clamp(-1.0, 1.0), seed)
        counter[0] += len(evaluations)
        cand_problem = problem.repeat_interleave(k) if k > 1 else problem
        jets = self.candidate_derivatives
        if jets is None:
            jets = problem.batch_size * k <= self.JET_ROWS
        if not self._slices_rows():
            jets = True  # per-robot instances that map rows to robots over the whole batch only
        offset = sum(e.total.shape[0] for e in evaluations)
        for i in range(self.max_iter + self.extra_iter):
            if i == self.max_iter:
                state = self.quality_check(state)

            if not bool(state[5].any()):
                break
            state, ev = self.iteration(state, cand_problem, seed, None if jets else problem)
            counter[0] += 1
            evaluations.append(ev)
            src = torch.where(state[8] >= 0, state[8] + offset, src)
            offset += ev.total.shape[0]
        evaluation = select_evaluation(concat_evaluations(evaluations), src)
        x, f, _, _, _, _, converged, iterations, _ = state
        return Optimum(x, f, iterations, converged, evaluation)
