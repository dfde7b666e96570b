"""Projected trust-region Newton on the input box (the default NMPC solver, ``solver=pnewton``).

On x = u / u_max ∈ [−1, 1]^d, d = N_C·n (the box is the bound [5]; iterates are clipped onto it,
so u never leaves it). Gradients are exact (autograd); the Hessian is the forward difference of
exact gradients, from d + 1 stencil rows evaluated in the same batched call as the point itself
(:func:`~nnmpc.mpc.solvers.derivatives.value_grad_hessian`). Bertsekas-style active set:
coordinates at a bound whose gradient points outward are fixed; on the free ones the saddle-free
trust-region Newton step (|λ| of the Hessian, secular equation for the radius) is taken and
projected onto the box. Each iteration tries K trust radii at once (``radius_factors``) and keeps
the best acceptable candidate: one batched evaluation per iteration. Convergence is **per
problem**: a problem stops when its Newton decrement ½ gᵀ|H|⁻¹g on the free coordinates is below
``tol``·(1 + |J|), its free gradient is below ``gtol``, or its trust region collapses.

The step functions (:meth:`ProjectedNewton.first_point`, :meth:`~ProjectedNewton.model`,
:meth:`~ProjectedNewton.candidates`, :meth:`~ProjectedNewton.select`) are shared with the
compiled variant (:mod:`nnmpc.mpc.solvers.compiled`), which runs them inside traced graphs.
Shapes: R rows (problems × starts), d variables, K candidates per row.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any

import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, Solver, decision_tolerance, finite_rows, first_best
from nnmpc.mpc.solvers.derivatives import default_fd_step, value_grad_hessian
from nnmpc.params import Rule, check_fields, ge, int_ge, is_number, options_from

__all__ = ["NewtonOptions", "ProjectedNewton"]

_Fgh = Callable[[torch.Tensor], tuple[torch.Tensor, ...]]


def _positive_factors(factors: Any) -> bool:
    """A non-empty list of finite factors > 0."""
    return (isinstance(factors, Sequence) and not isinstance(factors, str) and len(factors) > 0
            and all(is_number(f) and f > 0 for f in factors))


@dataclass(frozen=True)
class NewtonOptions:
    """The iteration options of :class:`ProjectedNewton` (the ``solver.*`` keys of
    ``solver=pnewton``; each field's range is its rule).

    max_iter: iteration cap per problem (one batched evaluation each).
    tol: relative Newton-decrement tolerance.
    gtol: free-gradient tolerance (∞-norm, x units).
    initial_step: initial trust radius (x units).
    max_step: the radius is capped at 4·max_step.
    damping: eigenvalue floor of the saddle-free model, relative to the largest |λ|.
    fd_step: forward-difference step (default 1e-6 in float64, 1e-2 in float32).
    radius_factors: trust radii tried per iteration, relative to the current one.
    gradient_candidate: also try the long projected-gradient step clip(x − 2 g / ‖g‖∞) (helps
        from poor starts; it jumps to the bang-bang corner that weak, saturating motors often want).
    """

    max_iter: Annotated[int, int_ge(0)] = 8
    tol: Annotated[float, ge(0)] = 1e-7
    gtol: Annotated[float, ge(0)] = 1e-6
    initial_step: float = 0.5
    max_step: float = 2.0
    damping: float = 1e-6
    fd_step: float | None = None
    radius_factors: Annotated[Sequence[float], Rule(_positive_factors, "positive factors")] = (0.25, 1.0, 4.0)
    gradient_candidate: bool = False

    def __post_init__(self) -> None:
        check_fields(self, "solver.")


class ProjectedNewton(Solver):
    """Projected trust-region Newton (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.Solver`'s; ``multi_start`` defaults to 2:
    the warm start and zero input):
        options: a :class:`NewtonOptions`, or its fields as keyword arguments (``max_iter=8``).
    """

    name = "pnewton"
    _radius_factors: torch.Tensor
    Options = NewtonOptions

    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, options: NewtonOptions | None = None, **values: Any):
        super().__init__(objective, u_max, multi_start, seed, dtype)
        opts = options_from(NewtonOptions, options, values, "solver.")
        self.options = opts
        factors = tuple(float(r) for r in opts.radius_factors)
        self.max_iter = int(opts.max_iter)
        self.tol, self.gtol = float(opts.tol), float(opts.gtol)
        self.initial_step, self.max_step = float(opts.initial_step), float(opts.max_step)
        self.damping = float(opts.damping)
        self.fd_step = default_fd_step(opts.fd_step, dtype)
        self.gradient_candidate = bool(opts.gradient_candidate)
        self.register_buffer("_radius_factors", torch.tensor(sorted(factors), dtype=dtype), persistent=False)

    @property
    def n_candidates(self) -> int:
        """K: trust radii per iteration (+ the projected-gradient candidate)."""
        return self._radius_factors.shape[0] + int(self.gradient_candidate)

    # ------------------------------------------------------------------ step functions
    @staticmethod
    def first_point(fgh: _Fgh, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """First evaluation at the starts x (R, d) through ``fgh(x) -> f, g, H``; rows that cannot
        be evaluated restart at x = 0 (zero input). Returns x, f, g, H (g and H zeroed where still
        not finite) and the (R,) mask of finite rows."""
        f, g, hess = fgh(x)
        ok0 = torch.isfinite(f) & finite_rows(g) & finite_rows(hess)
        if not bool(ok0.all()):  # a start the model cannot evaluate: restart those at 0
            x = torch.where(ok0[:, None], x, torch.zeros_like(x))
            f2, g2, h2 = fgh(x)
            f, g = torch.where(ok0, f, f2), torch.where(ok0[:, None], g, g2)
            hess = torch.where(ok0[:, None, None], hess, h2)
        finite = torch.isfinite(f) & finite_rows(g) & finite_rows(hess)
        hess = torch.where(finite[:, None, None], hess, torch.zeros_like(hess))
        g = torch.where(finite[:, None], g, torch.zeros_like(g))
        return x, f, g, hess, finite

    def model(self, x: torch.Tensor, f: torch.Tensor, g: torch.Tensor, hess: torch.Tensor
              ) -> tuple[torch.Tensor, ...]:
        """Free set, saddle-free model on it and the stop test: gf (R, d) free gradient, vec
        (R, d, d) eigenvectors, curv (R, d) |λ| + damping, gt, gt2 (R, d) gradient in the
        eigenbasis and its square, done (R,)."""
        edge = 1.0 - 1e-12
        free = (~(((x >= edge) & (g < 0)) | ((x <= -edge) & (g > 0)))).to(x.dtype)
        gf = g * free
        hf = hess * (free[:, :, None] * free[:, None, :]) + torch.diag_embed(1.0 - free)
        lam, vec = torch.linalg.eigh(hf)
        gt = (gf[:, None, :] @ vec)[:, 0]
        lam = lam.abs()
        curv = lam + self.damping * (1.0 + lam[:, -1:].clamp_min(lam[:, :1]))
        gt2 = gt * gt
        done = (0.5 * (gt2 / curv).sum(-1) <= self.tol * (1.0 + f.abs())) | (gf.abs().amax(-1) <= self.gtol)
        return gf, vec, curv, gt, gt2, done

    def candidates(self, x: torch.Tensor, g: torch.Tensor, gt: torch.Tensor, gt2: torch.Tensor,
                   curv: torch.Tensor, vec: torch.Tensor, radius: torch.Tensor, active: torch.Tensor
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

    def select(self, x: torch.Tensor, f: torch.Tensor, gf: torch.Tensor, curv: torch.Tensor, vec: torch.Tensor,
               cand: torch.Tensor, fc: torch.Tensor, finite: torch.Tensor, radii: torch.Tensor,
               radius: torch.Tensor, active: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Ratio test and radius update: the best acceptable candidate per row, best (R, 1);
        acc (R,) whether it is taken; the new radius (R,). ``finite`` (R, K): the candidate's
        evaluation is usable."""
        s_n = cand - x[:, None]
        st = s_n @ vec
        pred = -((gf[:, None] * s_n).sum(-1) + 0.5 * (curv[:, None, :] * st * st).sum(-1))
        ratio = (f[:, None] - fc) / pred.clamp_min(1e-300)
        margin = decision_tolerance(f)  # decreases within round-off are no decrease
        good = finite & (ratio > 1e-4) & (fc < (f - margin)[:, None])
        best = first_best(torch.where(good, fc, math.inf), margin).unsqueeze(1)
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

    # ------------------------------------------------------------------ the loop
    def derivatives(self, problem: MPCProblem, counter: list[int]) -> _Fgh:
        """x (R, C, d) → J (R, C), g (R, C, d), H (R, C, d, d) for the R rows of ``problem``
        and C points per row (C = 1 or K; one batched evaluation, counted in ``counter[0]``):
        autograd gradients and their forward differences, every stencil row inside the box."""
        return value_grad_hessian(self.objective, problem, self.to_plan, self.fd_step, counter,
                                  candidates=(1, self.n_candidates), into_box=True)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        fgh = self.derivatives(problem, counter)
        batch, d = z0.shape
        x, f, g, hess, finite = self.first_point(lambda xx: tuple(t[:, 0] for t in fgh(xx[:, None])),
                                                 z0.clamp(-1.0, 1.0))
        converged = ~finite
        active = finite.clone()
        iterations = torch.zeros(batch, dtype=torch.long, device=x.device)
        radius = torch.full_like(f, self.initial_step)
        for _ in range(self.max_iter + 1):
            gf, vec, curv, gt, gt2, done = self.model(x, f, g, hess)
            converged = converged | (active & done)
            active = active & ~converged
            if not bool(active.any()) or int(iterations.max()) >= self.max_iter:
                break
            cand, radii = self.candidates(x, g, gt, gt2, curv, vec, radius, active)
            fc, gc, hc = fgh(cand)
            packed = torch.cat([cand, fc[..., None], gc, hc.flatten(2)], -1)  # (R, K, ·)
            best, acc, radius = self.select(x, f, gf, curv, vec, cand, fc, torch.isfinite(packed).all(-1), radii,
                                            radius, active)
            pick = packed.gather(1, best[..., None].expand(-1, 1, packed.shape[-1]))[:, 0]
            x = torch.where(acc[:, None], pick[:, :d], x)
            f = torch.where(acc, pick[:, d], f)
            g = torch.where(acc[:, None], pick[:, d + 1 : 2 * d + 1], g)
            hess = torch.where(acc[:, None, None], pick[:, 2 * d + 1 :].view(-1, d, d), hess)
            iterations += active.long()
            converged = converged | (active & ~acc & (radius < 1e-9))
            active = active & ~converged
        return Optimum(x, f, iterations, converged)
