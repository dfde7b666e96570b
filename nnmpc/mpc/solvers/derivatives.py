"""Objective derivatives for the solvers: exact gradients by autograd, Hessians as forward
differences of exact gradients evaluated as extra batch rows.

At NMPC sizes the per-op overhead dominates, so a point and its d perturbed copies evaluated in
one batched call cost little more than the point alone: the Hessian comes almost for free.
Shapes: R rows, d decision variables, C candidate points per row.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem

__all__ = ["default_fd_step", "value_and_grad", "value_grad_hessian"]

ToPlan = Callable[[torch.Tensor], torch.Tensor]


def default_fd_step(fd_step: float | None, dtype: torch.dtype) -> float:
    """The forward-difference step: ``fd_step`` if set, else 1e-6 (float64) or 1e-2 (float32)."""
    if fd_step is not None:
        return float(fd_step)
    return 1e-6 if dtype == torch.float64 else 1e-2


def value_and_grad(objective: MPCObjective, problem: MPCProblem, to_plan: ToPlan,
                   counter: list[int]) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    """z (R, d) → J (R,), ∂J/∂z (R, d) for the R rows of ``problem``."""

    def fg(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            z = z.detach().requires_grad_(True)
            total = objective(problem, to_plan(z)).total
            (grad,) = torch.autograd.grad(total.sum(), z)
        counter[0] += 1
        return total.detach(), grad

    return fg


def value_grad_hessian(objective: MPCObjective, problem: MPCProblem, to_plan: ToPlan, h: float,
                       counter: list[int], candidates: tuple[int, ...] = (1,), into_box: bool = False
                       ) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """x (R, C, d) → J (R, C), g (R, C, d), H (R, C, d, d): the value, the exact gradient and the
    symmetrised forward difference of the exact gradient, from the R·C·(d + 1) stencil rows
    evaluated in one call. ``candidates`` lists the C values the caller will use (the stencil
    problems are built once for each). With ``into_box`` the step points into [−1, 1]^d
    (backward where x_i > 0), so every evaluated row stays within the bounds."""
    problems: dict[int, MPCProblem] = {}

    def fgh(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        r, c, d = x.shape
        if c not in problems:
            problems[c] = problem.repeat_interleave(c * (d + 1))
        x = x.detach()
        eye = torch.eye(d, dtype=x.dtype, device=x.device)
        step = torch.where(x > 0, -h, h) if into_box else torch.full_like(x, h)  # (R, C, d)
        offsets = torch.cat([torch.zeros_like(x)[:, :, None], eye * step[:, :, None, :]], 2)  # (R, C, d+1, d)
        rows = r * c * (d + 1)
        with torch.enable_grad():
            xx = (x[:, :, None, :] + offsets).reshape(rows, d).requires_grad_(True)
            total = objective(problems[c], to_plan(xx)).total
            (grad,) = torch.autograd.grad(total.sum(), xx)
        counter[0] += 1
        grad = grad.view(r, c, d + 1, d)
        g = grad[:, :, 0]
        hess = (grad[:, :, 1:] - g[:, :, None]) / step[..., None]
        return total.detach().view(r, c, d + 1)[:, :, 0], g, 0.5 * (hess + hess.transpose(-1, -2))

    for c in candidates:
        problems[c] = problem.repeat_interleave(c * (objective.control_horizon * objective.n_joints + 1))
    return fgh
