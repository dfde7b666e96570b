"""Batched dense BFGS on unconstrained z with u = u_max·tanh(z) (``solver=bfgs``).

Per-problem inverse Hessians (R, d, d), backtracking Armijo line searches evaluated as one batch
(every row tries its own step length), per-problem convergence (Nocedal & Wright, Algorithm 6.1
with the initial scaling (6.20)).
"""

from __future__ import annotations

from typing import Annotated

import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, SquashedSolver, finite_rows
from nnmpc.mpc.solvers.derivatives import value_and_grad
from nnmpc.params import checked, int_ge

__all__ = ["BFGS"]


class BFGS(SquashedSolver):
    """Batched BFGS (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.SquashedSolver`'s):
        max_iter: iteration cap per problem.
        tol: relative cost-decrease tolerance; gtol: gradient tolerance (∞-norm).
        initial_step: the first step's length (z units).
        max_line_search: backtracking halvings per iteration.
    """

    name = "bfgs"

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, squash: str = "tanh", warm_limit: float = 0.99,
                 max_iter: Annotated[int, int_ge(0)] = 8, tol: float = 1e-7, gtol: float = 1e-6,
                 initial_step: float = 0.5, max_line_search: int = 8):
        super().__init__(objective, u_max, multi_start, seed, dtype, squash, warm_limit)
        self.max_iter, self.tol, self.gtol = int(max_iter), float(tol), float(gtol)
        self.initial_step, self.max_line_search = float(initial_step), int(max_line_search)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        fg = value_and_grad(self.objective, problem, self.to_plan, counter)
        z = z0
        batch, d = z.shape
        f, g = fg(z)
        ok0 = torch.isfinite(f) & finite_rows(g)
        if not bool(ok0.all()):  # a start the model cannot evaluate: restart those at zero input
            z = torch.where(ok0[:, None], z, torch.zeros_like(z))
            f2, g2 = fg(z)
            f, g = torch.where(ok0, f, f2), torch.where(ok0[:, None], g, g2)
        finite = torch.isfinite(f) & finite_rows(g)
        gnorm = g.abs().amax(-1)
        converged = finite & (gnorm <= self.gtol)
        active = finite & ~converged
        iterations = torch.zeros(batch, dtype=torch.long, device=z.device)
        eye = torch.eye(d, dtype=z.dtype, device=z.device)
        H = eye * (self.initial_step / gnorm.clamp_min(1e-12))[:, None, None]
        fresh = torch.ones(batch, dtype=torch.bool, device=z.device)  # H not yet scaled by curvature
        c1 = 1e-4
        for _ in range(self.max_iter):
            if not bool(active.any()):
                break
            p = -(H @ g[:, :, None])[:, :, 0]
            gp = (g * p).sum(-1)
            descent = gp < 0
            if not bool(descent.all()):  # safeguard: steepest descent where H lost definiteness
                p = torch.where(descent[:, None], p, -g * (self.initial_step / gnorm.clamp_min(1e-12))[:, None])
                gp = (g * p).sum(-1)
            p = p * active[:, None]
            alpha = torch.ones_like(f)
            for _ls in range(self.max_line_search):
                zt = z + alpha[:, None] * p
                ft, gt = fg(zt)
                acc = (ft <= f + c1 * alpha * gp) & torch.isfinite(ft) & finite_rows(gt)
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
            H = torch.where(first[:, None, None], eye * (sy / yy.clamp_min(1e-300))[:, None, None], H)
            fresh = fresh & ~upd
            rho = torch.where(upd, 1.0 / sy.where(upd, torch.ones_like(sy)), torch.zeros_like(sy))
            Hy = (H @ y[:, :, None])[:, :, 0]
            yHy = (y * Hy).sum(-1)
            # BFGS inverse update (N&W 6.17), expanded: H − ρ(s Hyᵀ + Hy sᵀ) + (ρ² yᵀHy + ρ) s sᵀ
            sHy = s[:, :, None] * Hy[:, None, :]
            H = (H - rho[:, None, None] * (sHy + sHy.transpose(1, 2))
                 + ((rho * rho * yHy + rho)[:, None, None] * (s[:, :, None] * s[:, None, :])))
            decrease = f - ft
            z = torch.where(acc[:, None], zt, z)
            f = torch.where(acc, ft, f)
            g = torch.where(acc[:, None], gt, g)
            gnorm = g.abs().amax(-1)
            iterations += active.long()
            done = acc & ((gnorm <= self.gtol) | (decrease <= self.tol * (1.0 + f.abs())))
            converged = converged | done | (active & ~acc)  # failed line search: no descent left
            active = active & ~converged
        return Optimum(z, f, iterations, converged)
