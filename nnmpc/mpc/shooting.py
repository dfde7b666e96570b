"""Autograd single-shooting NMPC solver (SPEC §8).

The decision variables are the voltages of the plan (B, N_C, n), kept within ±V_max **by
construction** (constraint [5]); the other constraints are penalties in the cost. Gradients come
from backpropagating through the differentiable rollout. B problems are solved in one batched
call: autograd sees the sum of the B independent costs, so each problem's gradient is its own.

Optimizers (``optimizer=``), chosen by ``benchmarks/solver.py``:

- ``"pnewton"`` (default): projected trust-region Newton on x = u / V_max ∈ [−1, 1]^d,
  d = N_C·n (the box is the bound; iterates are clipped onto it, so u = V_max·clip(x) never
  leaves it). Gradients are exact (autograd); the Hessian is the forward difference of exact
  gradients, from d + 1 stencil rows evaluated in the same batched call as the point itself
  (the per-op overhead dominates at these sizes, so 27 rows cost ≈ 1.3× one row). Each
  iteration tries K trust radii at once (``radius_factors``) and keeps the best acceptable
  candidate, so one batched evaluation per iteration. Convergence is **per problem**: a problem
  stops (is frozen) when its Newton decrement ½ gᵀ|H|⁻¹g on the free coordinates is below
  ``tol``·(1 + |J|), its free gradient is below ``gtol``, or its trust region collapses; the loop
  ends when all have stopped or after ``max_iter`` iterations.
- ``"newton"``: the same trust-region Newton on unconstrained z with u = V_max·tanh(z) (or
  ``squash="sin"``); per-problem convergence.
- ``"bfgs"``: batched dense BFGS on z, per-problem inverse Hessians (B, d, d), backtracking
  Armijo line searches evaluated as one batch, per-problem convergence.
- ``"lbfgs"``: ``torch.optim.LBFGS`` (strong-Wolfe) on z and the summed cost. Its line search and
  curvature pairs are shared by the batch, so convergence is **global** (the sum).
- ``"adam"``: ``torch.optim.Adam`` on z. Adam is element-wise, so its iterates are those of B
  separate runs; it stops **globally** (every problem's gradient below ``gtol``) or at the cap.

The tanh parametrisation puts a bound-active optimum at |z| → ∞, where the gradient vanishes like
1 − tanh²: with motors this weak many optima saturate, so the z-space optimizers stall near the
bounds (see the benchmark); hence the projected default.

In every case the best iterate seen per problem is returned (J never exceeds the warm start's J),
and a problem whose result is non-finite falls back to the shifted previous plan.

Warm start: the previous solution shifted by one sample (:func:`~nnmpc.mpc.objective.shift_plan`),
with NaN → 0 V and anything beyond ±V_max clipped (z-space: |u| ≤ ``warm_limit``·V_max so tanh is
not saturated). Multi-start (``multi_start`` = S ≥ 2, default 2): start 0 is the warm start,
start 1 zero volts, starts ≥ 2 random (seeded, the same for every problem); all B·S problems are
solved as one batch (rows b·S + s) and each problem keeps its best.

The model must accept batches of B·S·K·(d + 1) rows (pnewton) or B·S rows (the others), problem-
major (rows of problem b are contiguous): a single-instance model broadcasts, the oracle repeats
its observed state, and a per-instance adapted model with B output layers (B robots, each with its
own adapted weights) maps each block of rows to its instance, so a batched solve equals B separate
solves (tested).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import nn

from nnmpc.mpc.objective import Evaluation, MPCObjective, SolveResult, fallback_plan
from nnmpc.mpc.rollout import MPCProblem

if TYPE_CHECKING:
    from nnmpc.mpc.compiled_newton import CompiledProjectedNewton

__all__ = ["ShootingSolver", "finalize_result"]

log = logging.getLogger(__name__)

_OPTIMIZERS = ("pnewton", "newton", "bfgs", "lbfgs", "adam")


def _finite_rows(x: torch.Tensor) -> torch.Tensor:
    """(B, ...) → (B,) bool, all entries finite."""
    return torch.isfinite(x).flatten(1).all(-1)


def finalize_result(
    objective: MPCObjective,
    problem: MPCProblem,
    plan: torch.Tensor,
    previous_plan: torch.Tensor | None,
    v_max: float,
    iterations: torch.Tensor,
    converged: torch.Tensor,
    evaluations: int,
    start: float,
    method: str,
    evaluate: Callable[[MPCProblem, torch.Tensor], Evaluation] | None = None,
) -> SolveResult:
    """Evaluate the solved plan once more (no grad), apply the fallback where it is not finite
    or not within ±V_max, and pack a :class:`SolveResult`. Shared by all solvers; ``evaluate``
    (default: the objective itself) is how the plan is evaluated."""
    if evaluate is None:
        evaluate = objective
    b, n_c, n = plan.shape
    fb = fallback_plan(previous_plan, (b, n_c, n), v_max, plan.dtype, plan.device)
    with torch.no_grad():
        bad = ~_finite_rows(plan) | (plan.abs() > v_max).flatten(1).any(-1)
        plan = torch.where(bad[:, None, None], fb, plan)
        ev = evaluate(problem, plan)
        bad_cost = ~torch.isfinite(ev.total)
        if bool(bad_cost.any()):
            plan = torch.where(bad_cost[:, None, None], fb, plan)
            ev = evaluate(problem, plan)
        fallback = bad | bad_cost
    n_fb = int(fallback.sum())
    if n_fb:
        log.warning(
            "%s: %d of %d problems fell back to the shifted previous plan",
            method,
            n_fb,
            plan.shape[0],
        )
        status = "fallback"
    else:
        status = "ok" if bool(converged.all()) else "max_iter"
    return SolveResult(
        voltage=plan[:, 0].clone(),
        plan=plan,
        prediction=ev.prediction.detach(),
        cost=ev.total.detach(),
        terms={k: v.detach() for k, v in ev.terms.items()},
        iterations=iterations,
        evaluations=evaluations,
        solve_time=time.perf_counter() - start,
        converged=converged & ~fallback,
        fallback=fallback,
        status=status,
        method=method,
    )


class ShootingSolver(nn.Module):
    """Batched autograd shooting (see the module docstring).

    Args:
        objective: the NMPC objective (model + kinematics + cost, N_P, N_C).
        v_max: voltage bound in V (SPEC §3: 24).
        optimizer: ``"pnewton"`` (default) | ``"newton"`` | ``"bfgs"`` | ``"lbfgs"`` | ``"adam"``.
        max_iter: iteration cap per problem (``lbfgs``: of ``torch.optim.LBFGS``).
        tol: relative tolerance: Newton decrement (pnewton, newton), cost decrease (bfgs),
            ``tolerance_change`` (lbfgs).
        gtol: gradient tolerance (∞-norm; pnewton: of the free coordinates).
        lr: Adam learning rate (z units); L-BFGS ``lr``.
        initial_step: pnewton initial trust radius (x units); bfgs first step (z units).
        max_line_search: bfgs backtracking halvings per iteration.
        history_size: L-BFGS memory.
        multi_start: number of starts S solved as one batch (1 = the warm start only).
        squash: z-space optimizers: ``"tanh"`` (u = V_max tanh z) or ``"sin"``.
        warm_limit: z-space optimizers: |u| / V_max cap of the starts (keeps dz/du finite).
        seed: RNG seed of the random starts.
        damping: Newton eigenvalue floor, relative to the largest |λ|.
        max_step: z-space Newton trust radius; pnewton radii are capped at 4·max_step.
        fd_step: forward-difference step of the Hessian (default 1e-6 in float64, 1e-2 in
            float32).
        radius_factors: pnewton trust radii tried per iteration, relative to the current one.
        gradient_candidate: pnewton also tries the long projected-gradient step
            clip(x − 2 g / ‖g‖∞) (helps from poor starts, costs d + 1 rows).
        dtype: dtype of the decision variables and of the problem tensors (the model and the
            kinematics must accept it).
        compile: ``pnewton`` only: run each iteration as one ``torch.compile``-d graph
            (:mod:`nnmpc.mpc.compiled_newton`; candidates evaluated without gradient, the
            Hessian only at the accepted point). The first solve of a new shape compiles (tens
            of seconds, cached on disk).
    """

    _radius_factors: torch.Tensor

    def __init__(
        self,
        objective: MPCObjective,
        v_max: float = 24.0,
        optimizer: str = "pnewton",
        max_iter: int = 8,
        tol: float = 1e-7,
        gtol: float = 1e-6,
        lr: float = 0.3,
        initial_step: float = 0.5,
        max_line_search: int = 8,
        history_size: int = 10,
        multi_start: int = 2,
        squash: str = "tanh",
        warm_limit: float = 0.99,
        seed: int = 0,
        damping: float = 1e-6,
        max_step: float = 2.0,
        fd_step: float | None = None,
        radius_factors: tuple[float, ...] = (0.25, 1.0, 4.0),
        gradient_candidate: bool = False,
        dtype: torch.dtype = torch.float64,
        compile: bool = False,
    ):
        super().__init__()
        if optimizer not in _OPTIMIZERS:
            raise ValueError(f"solver.optimizer: must be one of {_OPTIMIZERS}, got {optimizer!r}")
        if not (math.isfinite(v_max) and v_max > 0):
            raise ValueError(f"solver.v_max: must be > 0, got {v_max}")
        if int(max_iter) != max_iter or max_iter < 0:
            raise ValueError(f"solver.max_iter: must be an integer >= 0, got {max_iter}")
        if int(multi_start) != multi_start or multi_start < 1:
            raise ValueError(f"solver.multi_start: must be an integer >= 1, got {multi_start}")
        if squash not in ("tanh", "sin"):
            raise ValueError(f"solver.squash: must be 'tanh' or 'sin', got {squash!r}")
        if not 0 < warm_limit < 1:
            raise ValueError(f"solver.warm_limit: must be in (0, 1), got {warm_limit}")
        self.objective = objective
        self.v_max = float(v_max)
        self.optimizer = optimizer
        self.max_iter = int(max_iter)
        self.tol, self.gtol, self.lr = float(tol), float(gtol), float(lr)
        self.initial_step = float(initial_step)
        self.max_line_search = int(max_line_search)
        self.history_size = int(history_size)
        self.multi_start = int(multi_start)
        self.squash, self.warm_limit = squash, float(warm_limit)
        self.seed = int(seed)
        self.damping, self.max_step = float(damping), float(max_step)
        self.radius_factors = tuple(float(r) for r in radius_factors)
        self.gradient_candidate = bool(gradient_candidate)
        if not self.radius_factors or min(self.radius_factors) <= 0:
            raise ValueError(f"solver.radius_factors: need positive factors, got {radius_factors}")
        self.fd_step = None if fd_step is None else float(fd_step)
        self.dtype = dtype
        if compile and optimizer != "pnewton":
            raise ValueError(f"solver.compile: only the 'pnewton' optimizer compiles, got {optimizer!r}")
        self.compiled = bool(compile)
        self._compiled: CompiledProjectedNewton | None = None  # built at the first compiled solve
        self.register_buffer(
            "_radius_factors",
            torch.tensor(sorted(self.radius_factors), dtype=dtype),
            persistent=False,
        )

    # ------------------------------------------------------------------ helpers
    def _plan_shape(self, batch: int) -> tuple[int, int, int]:
        return batch, self.objective.control_horizon, self.objective.n_joints

    def voltage(self, z: torch.Tensor) -> torch.Tensor:
        """u = V_max·tanh(z), V_max·sin(z), or V_max·clip(z, −1, 1) for ``pnewton``: always
        within ±V_max."""
        if self.optimizer == "pnewton":
            return self.v_max * z.clamp(-1.0, 1.0)
        return self.v_max * (torch.tanh(z) if self.squash == "tanh" else torch.sin(z))

    def decision(self, u: torch.Tensor) -> torch.Tensor:
        """z of voltages u (inverse of :meth:`voltage`), with |u| capped at warm_limit·V_max
        (not for ``pnewton``, which works on the box itself)."""
        if self.optimizer == "pnewton":
            return (u / self.v_max).clamp(-1.0, 1.0)
        r = (u / self.v_max).clamp(-self.warm_limit, self.warm_limit)
        return torch.atanh(r) if self.squash == "tanh" else torch.asin(r)

    def _initial_z(self, start_plan: torch.Tensor, batch: int) -> torch.Tensor:
        """z (B·S, d) of every start; start_plan (B, N_C, n) already sanitised."""
        z0 = self.decision(start_plan).flatten(1)
        s = self.multi_start
        if s == 1:
            return z0
        d = z0.shape[1]
        starts = [z0, torch.zeros_like(z0)]
        if s > 2:
            gen = torch.Generator().manual_seed(self.seed)
            # the same random starts for every problem, so a batch solves like B single calls
            rnd = (2 * torch.rand(s - 2, 1, d, generator=gen, dtype=torch.float64) - 1) * self.v_max
            rnd = self.decision(rnd.to(dtype=z0.dtype, device=z0.device)).expand(-1, batch, -1)
            starts += list(rnd.unbind(0))
        return torch.stack(starts[:s], 1).reshape(batch * s, d)

    def _make_fg(self, problem: MPCProblem, counter: list[int]) -> Callable:
        shape = (problem.batch_size, self.objective.control_horizon, self.objective.n_joints)
        voltage, objective = self.voltage, self.objective

        def fg(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            with torch.enable_grad():
                z = z.detach().requires_grad_(True)
                total = objective(problem, voltage(z.view(shape))).total
                (grad,) = torch.autograd.grad(total.sum(), z)
            counter[0] += 1
            return total.detach(), grad

        return fg

    # ------------------------------------------------------------------ optimizers
    def _bfgs(self, fg, z: torch.Tensor):
        """Batched BFGS, per-problem Armijo backtracking; returns z, f, iterations, converged."""
        batch, d = z.shape
        f, g = fg(z)
        ok0 = torch.isfinite(f) & _finite_rows(g)
        if not bool(ok0.all()):  # a start the model cannot evaluate: restart those at 0 V
            z = torch.where(ok0[:, None], z, torch.zeros_like(z))
            f2, g2 = fg(z)
            f, g = torch.where(ok0, f, f2), torch.where(ok0[:, None], g, g2)
        finite = torch.isfinite(f) & _finite_rows(g)
        gnorm = g.abs().amax(-1)
        converged = finite & (gnorm <= self.gtol)
        active = finite & ~converged
        iterations = torch.zeros(batch, dtype=torch.long, device=z.device)
        eye = torch.eye(d, dtype=z.dtype, device=z.device)
        H = eye * (self.initial_step / gnorm.clamp_min(1e-12))[:, None, None]
        fresh = torch.ones(
            batch, dtype=torch.bool, device=z.device
        )  # H not yet scaled by curvature
        c1 = 1e-4
        for _ in range(self.max_iter):
            if not bool(active.any()):
                break
            p = -(H @ g[:, :, None])[:, :, 0]
            gp = (g * p).sum(-1)
            descent = gp < 0
            if not bool(descent.all()):  # safeguard: steepest descent where H lost definiteness
                p = torch.where(
                    descent[:, None], p, -g * (self.initial_step / gnorm.clamp_min(1e-12))[:, None]
                )
                gp = (g * p).sum(-1)
            p = p * active[:, None]
            alpha = torch.ones_like(f)
            for _ls in range(self.max_line_search):
                zt = z + alpha[:, None] * p
                ft, gt = fg(zt)
                acc = (ft <= f + c1 * alpha * gp) & torch.isfinite(ft) & _finite_rows(gt)
                if bool((acc | ~active).all()):
                    break
                alpha = torch.where(acc, alpha, 0.5 * alpha)
            acc = acc & active
            s = torch.where(acc[:, None], zt - z, 0.0)
            y = torch.where(acc[:, None], gt - g, 0.0)
            sy = (s * y).sum(-1)
            yy = (y * y).sum(-1)
            upd = acc & (sy > 1e-12 * torch.sqrt(yy * (s * s).sum(-1)).clamp_min(1e-300))
            # Nocedal & Wright (6.20): scale the first inverse Hessian by sᵀy / yᵀy.
            first = upd & fresh
            H = torch.where(
                first[:, None, None], eye * (sy / yy.clamp_min(1e-300))[:, None, None], H
            )
            fresh = fresh & ~upd
            rho = torch.where(upd, 1.0 / sy.where(upd, torch.ones_like(sy)), torch.zeros_like(sy))
            Hy = (H @ y[:, :, None])[:, :, 0]
            yHy = (y * Hy).sum(-1)
            # BFGS inverse update (N&W 6.17), expanded: H − ρ(s Hyᵀ + Hy sᵀ) + (ρ² yᵀHy + ρ) s sᵀ
            sHy = s[:, :, None] * Hy[:, None, :]
            H = (
                H
                - rho[:, None, None] * (sHy + sHy.transpose(1, 2))
                + ((rho * rho * yHy + rho)[:, None, None] * (s[:, :, None] * s[:, None, :]))
            )
            decrease = f - ft
            z = torch.where(acc[:, None], zt, z)
            f = torch.where(acc, ft, f)
            g = torch.where(acc[:, None], gt, g)
            gnorm = g.abs().amax(-1)
            iterations += active.long()
            done = acc & ((gnorm <= self.gtol) | (decrease <= self.tol * (1.0 + f.abs())))
            converged = converged | done | (active & ~acc)  # failed line search: no descent left
            active = active & ~converged
        return z, f, iterations, converged

    def _make_fgh(self, problem: MPCProblem, counter: list[int]) -> Callable:
        """Batched value, exact gradient and finite-difference Hessian (of the exact gradient).

        Each problem's z and its d forward-perturbed copies z + h e_i are evaluated as one batch of
        B·(d+1) rows: the per-op overhead dominates at these sizes, so this costs little more than
        one gradient (measured: 1.13x for d = 8, B = 1)."""
        n_c, n = self.objective.control_horizon, self.objective.n_joints
        d = n_c * n
        stencil_problem = problem.repeat_interleave(d + 1)
        rows = stencil_problem.batch_size
        h = (
            self.fd_step
            if self.fd_step is not None
            else (1e-6 if self.dtype == torch.float64 else 1e-2)
        )
        stencil = torch.cat(
            [
                torch.zeros(1, d, dtype=self.dtype, device=problem.theta.device),
                h * torch.eye(d, dtype=self.dtype, device=problem.theta.device),
            ]
        )
        voltage, objective = self.voltage, self.objective

        def fgh(z: torch.Tensor):
            b = z.shape[0]
            with torch.enable_grad():
                zz = (z.detach()[:, None, :] + stencil).reshape(rows, d).requires_grad_(True)
                total = objective(stencil_problem, voltage(zz.view(rows, n_c, n))).total
                (grad,) = torch.autograd.grad(total.sum(), zz)
            counter[0] += 1
            grad = grad.view(b, d + 1, d)
            g = grad[:, 0]
            hess = (grad[:, 1:] - g[:, None]) / h
            return total.detach().view(b, d + 1)[:, 0], g, 0.5 * (hess + hess.transpose(1, 2))

        return fgh

    def _newton(self, fgh, z: torch.Tensor):
        """Trust-region saddle-free Newton, per problem; returns z, f, iterations, converged.

        With H = V diag(λ) Vᵀ the FD Hessian, the model m(p) = gᵀp + ½ pᵀ V|λ|Vᵀ p is minimised
        in the ball ‖p‖ ≤ Δ: p = −V (Vᵀg / (|λ| + μ)) with μ ≥ 0 from a few Newton steps on
        the secular equation 1/‖p(μ)‖ = 1/Δ (Moré & Sorensen). Steps are accepted when the actual
        decrease is at least 1e-4 of the predicted one; Δ shrinks (×¼) when the ratio is below ¼
        and doubles when it is above ¾ at the boundary. A problem stops when ‖g‖∞ ≤ gtol, when
        its Newton decrement ½ gᵀ|H|⁻¹g is below tol·(1 + |J|), or when Δ < 1e-9.
        One batched evaluation per iteration."""
        batch = z.shape[0]
        z, f, g, hess, finite = self._first_point(fgh, z)
        converged = finite & (g.abs().amax(-1) <= self.gtol)
        active = finite & ~converged
        iterations = torch.zeros(batch, dtype=torch.long, device=z.device)
        radius = torch.full_like(f, self.max_step)
        for _ in range(self.max_iter + 1):
            lam, vec = torch.linalg.eigh(hess)
            gt = (vec.transpose(1, 2) @ g[:, :, None])[:, :, 0]  # g in the eigenbasis
            curv = lam.abs() + self.damping * (1.0 + lam.abs().amax(-1, keepdim=True))
            gt2 = gt * gt
            decrement = 0.5 * (gt2 / curv).sum(-1)
            converged = converged | (active & (decrement <= self.tol * (1.0 + f.abs())))
            active = active & ~converged
            if not bool(active.any()) or int(iterations.max()) >= self.max_iter:
                break
            mu = torch.zeros_like(f)
            for _sec in range(6):  # secular equation; stays at μ = 0 inside the ball
                c = curv + mu[:, None]
                norm2 = (gt2 / (c * c)).sum(-1)
                s3 = (gt2 / (c * c * c)).sum(-1).clamp_min(1e-300)
                norm = norm2.sqrt()
                mu = (mu + (norm / radius - 1.0).clamp_min(0.0) * norm2 / s3).clamp_min(0.0)
            c = curv + mu[:, None]
            pt = -gt / c
            p = (vec @ pt[:, :, None])[:, :, 0] * active[:, None]
            pred = -((gt * pt).sum(-1) + 0.5 * (curv * pt * pt).sum(-1))  # > 0
            zt = z + p
            ft, gt_new, ht = fgh(zt)
            actual = f - ft
            ratio = actual / pred.clamp_min(1e-300)
            ok = torch.isfinite(ft) & _finite_rows(gt_new) & _finite_rows(ht)
            acc = active & ok & (ratio > 1e-4)
            step = p.norm(dim=-1)
            grow = acc & (ratio > 0.75) & (step >= 0.99 * radius)
            radius = torch.where(acc | ~active, radius, 0.25 * step)
            radius = torch.where(grow, (2.0 * radius).clamp_max(4.0 * self.max_step), radius)
            z = torch.where(acc[:, None], zt, z)
            f = torch.where(acc, ft, f)
            g = torch.where(acc[:, None], gt_new, g)
            hess = torch.where(acc[:, None, None], ht, hess)
            iterations += active.long()
            converged = (
                converged | (acc & (g.abs().amax(-1) <= self.gtol)) | (active & (radius < 1e-9))
            )
            active = active & ~converged
        return z, f, iterations, converged

    def _make_fgh_box(self, problem: MPCProblem, counter: list[int], n_cand: int) -> Callable:
        """Like :meth:`_make_fgh` in x = u / V_max ∈ [−1, 1]^d, for ``n_cand`` candidate points
        per problem: x (B, C, d) → f (B, C), g (B, C, d), H (B, C, d, d). The FD step points into
        the box (backward difference where x_i > 0), so every evaluated voltage is within ±V_max."""
        n_c, n = self.objective.control_horizon, self.objective.n_joints
        d = n_c * n
        problems = {c: problem.repeat_interleave(c * (d + 1)) for c in (1, n_cand)}
        h = (
            self.fd_step
            if self.fd_step is not None
            else (1e-6 if self.dtype == torch.float64 else 1e-2)
        )
        eye = torch.eye(d, dtype=self.dtype, device=problem.theta.device)
        zero = torch.zeros(1, d, dtype=self.dtype, device=problem.theta.device)
        v_max, objective = self.v_max, self.objective

        def fgh(x: torch.Tensor):
            b, c = x.shape[0], x.shape[1]
            x = x.detach()
            step = torch.where(x > 0, -h, h)  # (B, C, d), into the box
            offsets = torch.cat(
                [zero.expand(b, c, d)[:, :, None], eye * step[:, :, None, :]], 2
            )  # (B, C, d+1, d)
            rows = b * c * (d + 1)
            with torch.enable_grad():
                xx = (x[:, :, None, :] + offsets).reshape(rows, d).requires_grad_(True)
                total = objective(problems[c], v_max * xx.view(rows, n_c, n)).total
                (grad,) = torch.autograd.grad(total.sum(), xx)
            counter[0] += 1
            grad = grad.view(b, c, d + 1, d)
            g = grad[:, :, 0]
            hess = (grad[:, :, 1:] - g[:, :, None]) / step[..., None]
            return (
                total.detach().view(b, c, d + 1)[:, :, 0],
                g,
                0.5 * (hess + hess.transpose(-1, -2)),
            )

        return fgh

    # ------------------------------------------------------------------ pnewton steps
    # Shared by the eager loop (:meth:`_pnewton`) and the compiled iteration
    # (:mod:`nnmpc.mpc.compiled_newton`); R rows, d variables, K candidates per row.
    def _pn_model(
        self, x: torch.Tensor, f: torch.Tensor, g: torch.Tensor, hess: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        """Free set, saddle-free model on it and stop test: gf (R, d) free gradient, vec (R, d, d)
        eigenvectors, curv (R, d) |λ| + damping, gt, gt2 (R, d) gradient in the eigenbasis and
        its square, done (R,) Newton decrement ≤ tol·(1 + |J|) or free gradient ≤ gtol."""
        edge = 1.0 - 1e-12
        free = (~(((x >= edge) & (g < 0)) | ((x <= -edge) & (g > 0)))).to(x.dtype)
        gf = g * free
        hf = hess * (free[:, :, None] * free[:, None, :]) + torch.diag_embed(1.0 - free)
        lam, vec = torch.linalg.eigh(hf)
        gt = (gf[:, None, :] @ vec)[:, 0]
        lam = lam.abs()
        curv = lam + self.damping * (1.0 + lam[:, -1:].clamp_min(lam[:, :1]))
        gt2 = gt * gt
        done = (0.5 * (gt2 / curv).sum(-1) <= self.tol * (1.0 + f.abs())) | (
            gf.abs().amax(-1) <= self.gtol
        )
        return gf, vec, curv, gt, gt2, done

    @staticmethod
    def _first_point(fgh: Callable, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """First evaluation of the Newton methods at the starts x (R, d) through
        ``fgh(x) -> f, g, H``; rows that cannot be evaluated restart at x = 0 (0 V). Returns x,
        f, g, H (g and H zeroed where still not finite) and the (R,) mask of finite rows."""
        f, g, hess = fgh(x)
        ok0 = torch.isfinite(f) & _finite_rows(g) & _finite_rows(hess)
        if not bool(ok0.all()):  # a start the model cannot evaluate: restart those at 0 V
            x = torch.where(ok0[:, None], x, torch.zeros_like(x))
            f2, g2, h2 = fgh(x)
            f, g = torch.where(ok0, f, f2), torch.where(ok0[:, None], g, g2)
            hess = torch.where(ok0[:, None, None], hess, h2)
        finite = torch.isfinite(f) & _finite_rows(g) & _finite_rows(hess)
        hess = torch.where(finite[:, None, None], hess, torch.zeros_like(hess))
        g = torch.where(finite[:, None], g, torch.zeros_like(g))
        return x, f, g, hess, finite

    def _pn_candidates(
        self,
        x: torch.Tensor,
        g: torch.Tensor,
        gt: torch.Tensor,
        gt2: torch.Tensor,
        curv: torch.Tensor,
        vec: torch.Tensor,
        radius: torch.Tensor,
        active: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Projected Newton steps for the K trust radii Δ·factors (and the long projected-gradient
        step, last, when enabled): candidates (R, K, d) (frozen rows repeat x) and radii (R, K)."""
        radii = radius[:, None] * self._radius_factors
        mu = torch.zeros_like(radii)
        gk2 = gt2[:, None, :]
        ck = curv[:, None, :]
        for _sec in range(3):  # secular equation for ‖p‖ = Δ (μ stays 0 inside the ball)
            inv = 1.0 / (ck + mu[..., None])
            w = gk2 * inv * inv
            norm2 = w.sum(-1)
            s3 = (w * inv).sum(-1).clamp_min(1e-300)
            mu = mu + (norm2.sqrt() / radii - 1.0).clamp_min(0.0) * norm2 / s3
        pt = -gt[:, None, :] / (ck + mu[..., None])  # (R, K, d) in the eigenbasis
        cand = (x[:, None] + pt @ vec.transpose(1, 2)).clamp(-1.0, 1.0)
        if self.gradient_candidate:
            x_grad = x - 2.0 * g / g.abs().amax(-1, keepdim=True).clamp_min(1e-300)
            cand = torch.cat([cand, x_grad.clamp(-1.0, 1.0)[:, None]], 1)
            radii = torch.cat([radii, radius[:, None]], 1)  # it leaves Δ as it is
        return torch.where(active[:, None, None], cand, x[:, None]), radii

    def _pn_select(
        self,
        x: torch.Tensor,
        f: torch.Tensor,
        gf: torch.Tensor,
        curv: torch.Tensor,
        vec: torch.Tensor,
        cand: torch.Tensor,
        fc: torch.Tensor,
        finite: torch.Tensor,
        radii: torch.Tensor,
        radius: torch.Tensor,
        active: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Ratio test and radius update: the best acceptable candidate per row, best (R, 1);
        acc (R,) whether it is taken; the new radius (R,). ``finite`` (R, K): the candidate's
        evaluation is usable."""
        s_n = cand - x[:, None]
        st = s_n @ vec
        pred = -((gf[:, None] * s_n).sum(-1) + 0.5 * (curv[:, None, :] * st * st).sum(-1))
        ratio = (f[:, None] - fc) / pred.clamp_min(1e-300)
        good = finite & (ratio > 1e-4) & (fc < f[:, None])
        best = torch.where(good, fc, math.inf).argmin(1, keepdim=True)
        acc = active & good.gather(1, best)[:, 0]
        r_best = ratio.gather(1, best)[:, 0]
        rad_best = radii.gather(1, best)[:, 0]
        at_edge = s_n.norm(dim=-1).gather(1, best)[:, 0] >= 0.99 * rad_best
        n_r = self._radius_factors.shape[0]
        grow = ((r_best > 0.75) & at_edge & (best[:, 0] < n_r)).to(x.dtype)
        factor = 1.0 + grow - 0.5 * (r_best < 0.25).to(x.dtype)
        new_radius = torch.where(acc, rad_best * factor, 0.25 * radius * self._radius_factors[0])
        radius = torch.where(active, new_radius.clamp_max(4.0 * self.max_step), radius)
        return best, acc, radius

    def _pnewton(self, fgh, x: torch.Tensor):
        """Projected trust-region Newton on the box x ∈ [−1, 1]^d (x = u / V_max), per problem.

        Bertsekas-style active set: coordinates at a bound whose gradient points outward are
        fixed; on the free ones the saddle-free trust-region Newton step of :meth:`_newton` is
        taken and projected onto the box. A second candidate, the long projected-gradient step
        clip(x − 2 g / ‖g‖∞), is evaluated in the same batched call (it jumps straight to the
        bang-bang corner that weak, saturating motors often want); the better candidate wins.
        Stops on a Newton decrement ≤ tol·(1 + |J|) (approximate KKT point), a projected gradient
        ≤ gtol, or a collapsed trust region. One batched evaluation per iteration."""
        batch, d = x.shape
        x, f, g, hess, finite = self._first_point(
            lambda xx: tuple(t[:, 0] for t in fgh(xx[:, None])), x.clamp(-1.0, 1.0)
        )
        converged = ~finite
        active = finite.clone()
        iterations = torch.zeros(batch, dtype=torch.long, device=x.device)
        radius = torch.full_like(f, self.initial_step)
        for _ in range(self.max_iter + 1):
            gf, vec, curv, gt, gt2, done = self._pn_model(x, f, g, hess)
            converged = converged | (active & done)
            active = active & ~converged
            if not bool(active.any()) or int(iterations.max()) >= self.max_iter:
                break
            cand, radii = self._pn_candidates(x, g, gt, gt2, curv, vec, radius, active)
            fc, gc, hc = fgh(cand)
            packed = torch.cat([cand, fc[..., None], gc, hc.flatten(2)], -1)  # (B, K, ·)
            best, acc, radius = self._pn_select(
                x, f, gf, curv, vec, cand, fc, torch.isfinite(packed).all(-1), radii, radius, active
            )
            pick = packed.gather(1, best[..., None].expand(-1, 1, packed.shape[-1]))[:, 0]
            x = torch.where(acc[:, None], pick[:, :d], x)
            f = torch.where(acc, pick[:, d], f)
            g = torch.where(acc[:, None], pick[:, d + 1 : 2 * d + 1], g)
            hess = torch.where(acc[:, None, None], pick[:, 2 * d + 1 :].view(-1, d, d), hess)
            iterations += active.long()
            converged = converged | (active & ~acc & (radius < 1e-9))
            active = active & ~converged
        return x, f, iterations, converged

    def _torch_optim(self, fg_loss, z0: torch.Tensor):
        """Adam or L-BFGS from ``torch.optim`` with best-iterate tracking."""
        batch = z0.shape[0]
        z = z0.clone().requires_grad_(True)
        best_z = z0.clone()
        best_f = torch.full((batch,), math.inf, dtype=z0.dtype, device=z0.device)
        gmax = [math.inf]

        def evaluate():
            total = fg_loss(z)
            with torch.no_grad():
                better = torch.isfinite(total) & (total < best_f)
                best_f.copy_(torch.where(better, total, best_f))
                best_z.copy_(torch.where(better[:, None], z, best_z))
            return total

        iterations = torch.zeros(batch, dtype=torch.long, device=z0.device)
        if self.optimizer == "adam":
            adam = torch.optim.Adam([z], lr=self.lr)
            for _ in range(self.max_iter):
                total = evaluate()
                (grad,) = torch.autograd.grad(total.sum(), z)
                z.grad = torch.nan_to_num(grad, 0.0, 0.0, 0.0)
                gmax[0] = float(z.grad.abs().amax())
                if gmax[0] <= self.gtol:
                    break
                adam.step()
                iterations += 1
            converged = torch.full((batch,), gmax[0] <= self.gtol, device=z0.device)
        else:
            opt = torch.optim.LBFGS(
                [z],
                lr=self.lr,
                max_iter=max(self.max_iter, 1),
                tolerance_grad=self.gtol,
                tolerance_change=self.tol,
                history_size=self.history_size,
                line_search_fn="strong_wolfe",
            )

            def closure():
                total = evaluate()
                loss = total.sum()
                (grad,) = torch.autograd.grad(loss, z)
                z.grad = grad
                gmax[0] = float(grad.abs().amax())
                return loss

            if self.max_iter > 0:
                try:
                    opt.step(closure)
                except (IndexError, RuntimeError) as exc:  # torch's strong-Wolfe search on NaN
                    log.debug("lbfgs stopped early: %s", exc)
            else:
                with torch.no_grad():
                    evaluate()
            n_iter = int(opt.state[z].get("n_iter", 0)) if self.max_iter > 0 else 0
            iterations += n_iter
            converged = torch.full(
                (batch,), n_iter < self.max_iter or gmax[0] <= self.gtol, device=z0.device
            )
        return best_z, best_f, iterations, converged

    # ------------------------------------------------------------------ public API
    def solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None = None) -> SolveResult:
        """Solve B problems; ``previous_plan`` (B, N_C, n) is the last call's ``result.plan``
        (shifted here). Never returns a voltage outside ±V_max or a non-finite one."""
        start = time.perf_counter()
        problem = problem.to(dtype=self.dtype)
        batch = problem.batch_size
        shape = self._plan_shape(batch)
        warm = fallback_plan(previous_plan, shape, self.v_max, self.dtype, problem.theta.device)
        z0 = self._initial_z(warm, batch)
        s = self.multi_start
        big = problem.repeat_interleave(s) if s > 1 else problem
        counter = [0]
        if self.optimizer == "pnewton" and self.compiled:
            if self._compiled is None:
                from nnmpc.mpc.compiled_newton import CompiledProjectedNewton

                self._compiled = CompiledProjectedNewton(self)
            z, f, iters, conv = self._compiled.solve(z0, big, counter)
        elif self.optimizer == "pnewton":
            z, f, iters, conv = self._pnewton(
                self._make_fgh_box(
                    big,
                    counter,
                    len(self.radius_factors) + int(self.gradient_candidate),
                ),
                z0,
            )
        elif self.optimizer == "newton":
            z, f, iters, conv = self._newton(self._make_fgh(big, counter), z0)
        elif self.optimizer == "bfgs":
            z, f, iters, conv = self._bfgs(self._make_fg(big, counter), z0)
        else:
            big_shape = self._plan_shape(big.batch_size)
            voltage, objective = self.voltage, self.objective

            def loss(zz: torch.Tensor) -> torch.Tensor:
                counter[0] += 1
                return objective(big, voltage(zz.view(big_shape))).total

            z, f, iters, conv = self._torch_optim(loss, z0)
        if s > 1:
            fs = torch.where(torch.isfinite(f), f, torch.full_like(f, math.inf)).view(batch, s)
            best = fs.argmin(1) + torch.arange(batch, device=fs.device) * s
            z, iters, conv = z[best], iters.view(batch, s).sum(1), conv[best]
        with torch.no_grad():
            plan = self.voltage(z.view(shape))
        return finalize_result(
            self.objective,
            problem,
            plan,
            previous_plan,
            self.v_max,
            iters,
            conv,
            counter[0],
            start,
            f"shooting-{self.optimizer}",
            None if self._compiled is None else self._compiled.evaluate,
        )

    def evaluate(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """The objective at ``plan`` (B, N_C, n) V, without gradient."""
        with torch.no_grad():
            return self.objective(problem.to(dtype=self.dtype), plan.to(self.dtype))
