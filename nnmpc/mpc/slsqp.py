"""SQP baseline: scipy's SLSQP on the same objective (SPEC §8; the paper used MATLAB fmincon SQP).

The fair version of the paper's solver: the same model, cost and penalties as the shooting
solver, exact gradients from autograd, and the voltage bounds |u| ≤ V_max as simple bounds
(on x = u / V_max ∈ [−1, 1], for conditioning). Problems are solved one at a time (SLSQP is
serial), each on a batch-of-one view of the problem, so the model must accept a batch of one
(a per-instance adapted model with B output layers does not). Same interface and result as
:class:`~nnmpc.mpc.shooting.ShootingSolver`.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import torch
from torch import nn

from nnmpc.mpc.objective import Evaluation, MPCObjective, SolveResult, fallback_plan
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.shooting import finalize_result

__all__ = ["SLSQPSolver"]


class SLSQPSolver(nn.Module):
    """``scipy.optimize.minimize(method="SLSQP")`` per problem.

    Args:
        objective: the NMPC objective.
        v_max: voltage bound in V.
        max_iter: SLSQP ``maxiter``.
        ftol: SLSQP ``ftol`` (its stopping tolerance on the cost change).
        dtype: dtype of the evaluation (float64 recommended).
    """

    def __init__(
        self,
        objective: MPCObjective,
        v_max: float = 24.0,
        max_iter: int = 100,
        ftol: float = 1e-6,
        dtype: torch.dtype = torch.float64,
    ):
        super().__init__()
        if not (math.isfinite(v_max) and v_max > 0):
            raise ValueError(f"solver.v_max: must be > 0, got {v_max}")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValueError(f"solver.max_iter: must be an integer >= 1, got {max_iter}")
        self.objective = objective
        self.v_max = float(v_max)
        self.max_iter = int(max_iter)
        self.ftol = float(ftol)
        self.dtype = dtype

    def _solve_one(self, problem: MPCProblem, x0: np.ndarray, counter: list[int]):
        shape = (1, self.objective.control_horizon, self.objective.n_joints)
        v_max, objective, dtype = self.v_max, self.objective, self.dtype

        def fun(x: np.ndarray):
            counter[0] += 1
            with torch.enable_grad():
                xt = torch.tensor(x, dtype=dtype).requires_grad_(True)
                total = objective(problem, v_max * xt.view(shape)).total.sum()
                (grad,) = torch.autograd.grad(total, xt)
            f = float(total.detach())
            if not math.isfinite(f):  # let SLSQP see a large value instead of NaN
                return 1e30, np.zeros_like(x)
            return f, grad.numpy().astype(np.float64)

        from scipy.optimize import minimize

        if fun(x0)[0] >= 1e30:  # a start the model cannot evaluate: start at 0 V (as shooting)
            x0 = np.zeros_like(x0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = minimize(
                fun,
                x0,
                jac=True,
                method="SLSQP",
                bounds=[(-1.0, 1.0)] * x0.size,
                options={"maxiter": self.max_iter, "ftol": self.ftol},
            )
        return np.clip(res.x, -1.0, 1.0), int(res.nit), bool(res.success)

    def solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None = None) -> SolveResult:
        """Solve B problems one by one; same contract as ``ShootingSolver.solve``."""
        start = time.perf_counter()
        problem = problem.to(dtype=self.dtype)
        batch = problem.batch_size
        shape = (batch, self.objective.control_horizon, self.objective.n_joints)
        warm = fallback_plan(previous_plan, shape, self.v_max, self.dtype, problem.theta.device)
        x0 = (warm / self.v_max).flatten(1).cpu().numpy().astype(np.float64)
        xs, iters, conv = [], [], []
        counter = [0]
        for b in range(batch):
            x, nit, ok = self._solve_one(problem.select(b), x0[b], counter)
            xs.append(x)
            iters.append(nit)
            conv.append(ok)
        plan = self.v_max * torch.tensor(np.stack(xs), dtype=self.dtype).view(shape)
        return finalize_result(
            self.objective,
            problem,
            plan,
            previous_plan,
            self.v_max,
            torch.tensor(iters),
            torch.tensor(conv),
            counter[0],
            start,
            "slsqp",
        )

    def evaluate(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """The objective at ``plan`` (B, N_C, n) V, without gradient."""
        with torch.no_grad():
            return self.objective(problem.to(dtype=self.dtype), plan.to(self.dtype))
