"""Trust-region saddle-free Newton on unconstrained z with u = u_max·tanh(z) (``solver=newton``).

With H = V diag(λ) Vᵀ the forward-difference Hessian of exact gradients, the model
m(p) = gᵀp + ½ pᵀ V|λ|Vᵀ p is minimised in the ball ‖p‖ ≤ Δ: p = −V (Vᵀg / (|λ| + μ)) with μ ≥ 0
from a few Newton steps on the secular equation 1/‖p(μ)‖ = 1/Δ (Moré & Sorensen). Steps are
accepted when the actual decrease is at least 1e-4 of the predicted one; Δ shrinks (×¼) when the
ratio is below ¼ and doubles when it is above ¾ at the boundary. A problem stops when ‖g‖∞ ≤ gtol,
when its Newton decrement ½ gᵀ|H|⁻¹g is below tol·(1 + |J|), or when Δ < 1e-9. Per-problem
convergence, one batched evaluation per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, SquashedSolver, finite_rows
from nnmpc.mpc.solvers.derivatives import default_fd_step, value_grad_hessian
from nnmpc.mpc.solvers.pnewton import ProjectedNewton
from nnmpc.params import check_fields, ge, int_ge, options_from

__all__ = ["SquashedNewton", "SquashedNewtonOptions"]


@dataclass(frozen=True)
class SquashedNewtonOptions:
    """The iteration options of :class:`SquashedNewton` (the ``solver.*`` keys of
    ``solver=newton``; each field's range is its rule).

    max_iter, tol, gtol: iteration cap, relative Newton-decrement and gradient tolerances.
    max_step: initial trust radius (z units); capped at 4·max_step.
    damping: eigenvalue floor, relative to the largest |λ|.
    fd_step: forward-difference step (default 1e-6 in float64, 1e-2 in float32).
    """

    max_iter: Annotated[int, int_ge(0)] = 8
    tol: Annotated[float, ge(0)] = 1e-7
    gtol: Annotated[float, ge(0)] = 1e-6
    max_step: float = 2.0
    damping: float = 1e-6
    fd_step: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, "solver.")


class SquashedNewton(SquashedSolver):
    """Trust-region Newton in z-space (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.SquashedSolver`'s):
        options: a :class:`SquashedNewtonOptions`, or its fields as keyword arguments.
    """

    name = "newton"
    Options = SquashedNewtonOptions

    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, squash: str = "tanh", warm_limit: float = 0.99,
                 options: SquashedNewtonOptions | None = None, **values: Any):
        super().__init__(objective, u_max, multi_start, seed, dtype, squash, warm_limit)
        opts = options_from(SquashedNewtonOptions, options, values, "solver.")
        self.options = opts
        self.max_iter, self.tol, self.gtol = int(opts.max_iter), float(opts.tol), float(opts.gtol)
        self.max_step, self.damping = float(opts.max_step), float(opts.damping)
        self.fd_step = default_fd_step(opts.fd_step, dtype)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        fgh3 = value_grad_hessian(self.objective, problem, self.to_plan, self.fd_step, counter)

        def fgh(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            f, g, h = fgh3(z[:, None])
            return f[:, 0], g[:, 0], h[:, 0]

        batch = z0.shape[0]
        z, f, g, hess, finite = ProjectedNewton.first_point(fgh, z0)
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
            ratio = (f - ft) / pred.clamp_min(1e-300)
            ok = torch.isfinite(ft) & finite_rows(gt_new) & finite_rows(ht)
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
            converged = converged | (acc & (g.abs().amax(-1) <= self.gtol)) | (active & (radius < 1e-9))
            active = active & ~converged
        return Optimum(z, f, iterations, converged)
