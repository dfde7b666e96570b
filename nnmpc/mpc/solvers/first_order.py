"""torch's own optimizers on unconstrained z with u = u_max·tanh(z): Adam (``solver=adam``) and
L-BFGS (``solver=lbfgs``), with best-iterate tracking per problem.

Both see the *sum* of the R costs. Adam is element-wise, so its iterates are those of R separate
runs; it stops when every row's gradient is below ``gtol`` or at the cap. L-BFGS's line search
and curvature pairs are shared by the batch, so its convergence is global (the sum).
"""

from __future__ import annotations

import logging
import math
from typing import Annotated

import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, SquashedSolver
from nnmpc.params import checked, int_ge

__all__ = ["LBFGS", "Adam"]

log = logging.getLogger(__name__)


class _BestIterate:
    """Keeps, per row, the best finite cost seen and its z."""

    def __init__(self, z0: torch.Tensor):
        self.z = z0.clone()
        self.f = torch.full((z0.shape[0],), math.inf, dtype=z0.dtype, device=z0.device)

    def see(self, z: torch.Tensor, total: torch.Tensor) -> None:
        with torch.no_grad():
            better = torch.isfinite(total) & (total < self.f)
            self.f.copy_(torch.where(better, total, self.f))
            self.z.copy_(torch.where(better[:, None], z, self.z))


class Adam(SquashedSolver):
    """``torch.optim.Adam`` on z (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.SquashedSolver`'s): max_iter (steps),
    gtol (∞-norm gradient tolerance over all rows), lr (z units).
    """

    name = "adam"

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, squash: str = "tanh", warm_limit: float = 0.99,
                 max_iter: Annotated[int, int_ge(0)] = 8, gtol: float = 1e-6, lr: float = 0.3):
        super().__init__(objective, u_max, multi_start, seed, dtype, squash, warm_limit)
        self.max_iter, self.gtol, self.lr = int(max_iter), float(gtol), float(lr)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        z = z0.clone().requires_grad_(True)
        best = _BestIterate(z0)
        adam = torch.optim.Adam([z], lr=self.lr)
        iterations = torch.zeros(z0.shape[0], dtype=torch.long, device=z0.device)
        gmax = math.inf
        with torch.enable_grad():
            for _ in range(self.max_iter):
                total = self.objective(problem, self.to_plan(z)).total
                counter[0] += 1
                best.see(z, total)
                (grad,) = torch.autograd.grad(total.sum(), z)
                z.grad = torch.nan_to_num(grad, 0.0, 0.0, 0.0)
                gmax = float(z.grad.abs().amax())
                if gmax <= self.gtol:
                    break
                adam.step()
                iterations += 1
        converged = torch.full((z0.shape[0],), gmax <= self.gtol, device=z0.device)
        return Optimum(best.z, best.f, iterations, converged)


class LBFGS(SquashedSolver):
    """``torch.optim.LBFGS`` with the strong-Wolfe line search on z and the summed cost.

    Args (besides :class:`~nnmpc.mpc.solvers.base.SquashedSolver`'s): max_iter (of
    ``torch.optim.LBFGS``), tol (its ``tolerance_change``), gtol (``tolerance_grad``), lr,
    history_size (curvature pairs kept).
    """

    name = "lbfgs"

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 2, seed: int = 0,
                 dtype: torch.dtype = torch.float64, squash: str = "tanh", warm_limit: float = 0.99,
                 max_iter: Annotated[int, int_ge(0)] = 8, tol: float = 1e-7, gtol: float = 1e-6, lr: float = 0.3,
                 history_size: int = 10):
        super().__init__(objective, u_max, multi_start, seed, dtype, squash, warm_limit)
        self.max_iter, self.tol, self.gtol = int(max_iter), float(tol), float(gtol)
        self.lr, self.history_size = float(lr), int(history_size)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        z = z0.clone().requires_grad_(True)
        best = _BestIterate(z0)
        gmax = [math.inf]
        opt = torch.optim.LBFGS([z], lr=self.lr, max_iter=max(self.max_iter, 1), tolerance_grad=self.gtol,
                                tolerance_change=self.tol, history_size=self.history_size,
                                line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            total = self.objective(problem, self.to_plan(z)).total
            counter[0] += 1
            best.see(z, total)
            loss = total.sum()
            (grad,) = torch.autograd.grad(loss, z)
            z.grad = grad
            gmax[0] = float(grad.abs().amax())
            return loss

        with torch.enable_grad():
            if self.max_iter > 0:
                try:
                    opt.step(closure)
                except (IndexError, RuntimeError) as exc:  # torch's strong-Wolfe search on NaN
                    log.debug("lbfgs stopped early: %s", exc)
            else:
                with torch.no_grad():
                    best.see(z, self.objective(problem, self.to_plan(z)).total)
                    counter[0] += 1
        n_iter = int(opt.state[z].get("n_iter", 0)) if self.max_iter > 0 else 0
        iterations = torch.full((z0.shape[0],), n_iter, dtype=torch.long, device=z0.device)
        converged = torch.full((z0.shape[0],), n_iter < self.max_iter or gmax[0] <= self.gtol, device=z0.device)
        return Optimum(best.z, best.f, iterations, converged)
