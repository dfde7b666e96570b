"""SQP baseline: scipy's SLSQP on the same objective (``solver=slsqp``; the paper used MATLAB
fmincon's SQP).

The fair version of the paper's solver: the same model, cost and penalties as the shooting
solvers, exact gradients from autograd, and the input bounds |u| ≤ u_max as simple bounds on
x = u / u_max ∈ [−1, 1] (for conditioning). Rows are solved one at a time (SLSQP is serial),
each on a batch-of-one view of the problem, so the model must accept a batch of one (a
per-instance adapted model with B output layers does not).
"""

from __future__ import annotations

import math
import warnings
from typing import Annotated

import numpy as np
import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, Solver
from nnmpc.params import checked, gt, int_ge

__all__ = ["SLSQP"]


class SLSQP(Solver):
    """``scipy.optimize.minimize(method="SLSQP")`` per row.

    Args (besides :class:`~nnmpc.mpc.solvers.base.Solver`'s; ``multi_start`` defaults to 1):
        max_iter: SLSQP ``maxiter``.
        ftol: SLSQP ``ftol`` (its stopping tolerance on the cost change).
    """

    name = "slsqp"

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 1, seed: int = 0,
                 dtype: torch.dtype = torch.float64, max_iter: Annotated[int, int_ge(1)] = 100,
                 ftol: Annotated[float, gt(0)] = 1e-6):
        super().__init__(objective, u_max, multi_start, seed, dtype)
        self.max_iter, self.ftol = int(max_iter), float(ftol)

    def _solve_one(self, problem: MPCProblem, x0: np.ndarray, counter: list[int]
                   ) -> tuple[np.ndarray, float, int, bool]:
        from scipy.optimize import minimize  # loaded by the solver=slsqp runs only

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            counter[0] += 1
            with torch.enable_grad():
                xt = torch.tensor(x, dtype=self.dtype).requires_grad_(True)
                total = self.objective(problem, self.to_plan(xt[None])).total.sum()
                (grad,) = torch.autograd.grad(total, xt)
            f = float(total.detach())
            if not math.isfinite(f):  # let SLSQP see a large value instead of NaN
                return 1e30, np.zeros_like(x)
            return f, grad.numpy().astype(np.float64)

        if fun(x0)[0] >= 1e30:  # a start the model cannot evaluate: start at zero input
            x0 = np.zeros_like(x0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = minimize(fun, x0, jac=True, method="SLSQP", bounds=[(-1.0, 1.0)] * x0.size,
                           options={"maxiter": self.max_iter, "ftol": self.ftol})
        x = np.clip(res.x, -1.0, 1.0)
        return x, float(res.fun), int(res.nit), bool(res.success)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        x0 = z0.detach().cpu().numpy().astype(np.float64)
        out = [self._solve_one(problem.select(r), x0[r], counter) for r in range(z0.shape[0])]
        z = torch.tensor(np.stack([o[0] for o in out]), dtype=self.dtype, device=z0.device)
        f = torch.tensor([o[1] if o[1] < 1e30 else math.inf for o in out], dtype=self.dtype, device=z0.device)
        return Optimum(z, f, torch.tensor([o[2] for o in out]), torch.tensor([o[3] for o in out]))
