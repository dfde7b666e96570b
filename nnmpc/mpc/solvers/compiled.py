"""The projected trust-region Newton of :mod:`nnmpc.mpc.solvers.pnewton` as whole-iteration
graphs (``solver=pnewton_compiled``).

Same algorithm as :class:`~nnmpc.mpc.solvers.pnewton.ProjectedNewton` (free set, saddle-free
trust-region Newton steps for K radii, ratio test, radius update, per-problem convergence), with
two changes that only pay off once everything is compiled:

- **one graph per iteration.** Candidate steps, their evaluation, the acceptance test, the new
  gradient and Hessian and the convergence test are one ``torch.compile``-d function; at NMPC
  sizes the eager solver spends most of its time in per-op dispatch.
- **candidates are evaluated without gradient**, and the gradient and forward-difference Hessian
  (d + 1 stencil rows, gradients from ``torch.func.grad``) only at the accepted point.

Shapes: R = B·S rows, d = N_C·n decision variables x = u / u_max ∈ [−1, 1]^d, K candidates.

The first call for a new shape (B, N_P, N_C, obstacle layout) compiles; the graphs are cached on
disk (``.torch_compile_cache`` inside the project unless ``TORCHINDUCTOR_CACHE_DIR`` is set). Each
new problem is a new set of input tensors to the same graphs: no recompilation per sample. Models
whose parameters change in place (online adaptation) are read afresh at every call. Compiling
needs a C++ compiler (inductor's CPU backend).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any

import torch

from nnmpc.mpc.objective import Evaluation
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers.base import Optimum, finite_rows
from nnmpc.mpc.solvers.pnewton import ProjectedNewton
from nnmpc.robot.plant import COMPILE_CACHE

__all__ = ["CompiledProjectedNewton"]

_State = tuple[torch.Tensor, ...]
# C++ wrapper code around the kernels: less Python per call.
_OPTIONS: dict[str, str | int | bool | Callable[..., Any]] = {"cpp_wrapper": True}


def _dense(t: torch.Tensor) -> torch.Tensor:
    """A copy with row-major strides, also along size-1 dimensions (``contiguous`` keeps those)."""
    return t.clone(memory_format=torch.contiguous_format)


def _contiguous(problem: MPCProblem) -> MPCProblem:
    """The problem with row-major tensors: compiled graphs guard on strides, and the problem's
    tensors are often views (slices of the last plan, expanded desired points)."""
    o = problem.obstacles

    def c(t: torch.Tensor | None) -> torch.Tensor | None:
        return None if t is None else _dense(t)

    return MPCProblem(
        _dense(problem.theta), _dense(problem.theta_prev), _dense(problem.desired),
        Obstacles(c(o.sphere_centers), c(o.sphere_radii), c(o.box_centers), c(o.box_half_extents)),
        c(problem.u_prev), c(problem.output_offset), c(problem.input_offset),
    )


class _DropEighShimWarning(logging.Filter):
    """Inductor's C++ wrapper has no shim for ``eigh`` and says so at every compile; it then
    calls the ATen kernel, which is what we want. Drop that one message."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "_linalg_eigh" not in record.getMessage()


def _quiet_eigh_fallback() -> None:
    logger = logging.getLogger("torch._inductor.ir")
    if not any(isinstance(f, _DropEighShimWarning) for f in logger.filters):
        logger.addFilter(_DropEighShimWarning())


class CompiledProjectedNewton(ProjectedNewton):
    """Projected trust-region Newton with one compiled graph per iteration (same arguments as
    :class:`~nnmpc.mpc.solvers.pnewton.ProjectedNewton`)."""

    name = "pnewton_compiled"

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._graphs: tuple[Callable, ...] | None = None  # compiled at the first solve

    def _compiled(self) -> tuple[Callable, ...]:
        if self._graphs is None:
            os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(COMPILE_CACHE))
            _quiet_eigh_fallback()
            self._graphs = tuple(torch.compile(fn, dynamic=False, options=_OPTIONS) for fn in (
                self._fgh, self._start, self._evaluate_graph, self._iteration))
        return self._graphs

    # ------------------------------------------------------------------ pieces (traced)
    def _value(self, x: torch.Tensor, problem: MPCProblem) -> torch.Tensor:
        """J (rows,) at x (rows, d)."""
        return self.objective(problem, self.to_plan(x)).total

    def _fgh(self, x: torch.Tensor, stencil_problem: MPCProblem) -> _State:
        """f (R,), exact g (R, d) and the forward-difference Hessian (R, d, d) of the exact
        gradient, from the R·(d + 1) stencil rows; the FD step points into the box."""
        r, d = x.shape
        step = torch.where(x > 0, -self.fd_step, self.fd_step)  # (R, d)
        rows = torch.cat([x[:, None], x[:, None] + torch.diag_embed(step)], 1).reshape(-1, d)

        def total_sum(xx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            total = self._value(xx, stencil_problem)
            return total.sum(), total

        grad, total = torch.func.grad(total_sum, has_aux=True)(rows)
        grad = grad.view(r, d + 1, d)
        g = grad[:, 0]
        hess = (grad[:, 1:] - g[:, None]) / step[..., None]
        # contiguous outputs: the next graph's inputs keep one stride pattern (no recompiles)
        f = _dense(total.view(r, d + 1)[:, 0])
        return f, _dense(g), _dense(0.5 * (hess + hess.transpose(-1, -2)))

    def _evaluate_graph(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        return self.objective(problem, plan)

    def _start(self, state: _State) -> _State:
        """Append the free-set model of the current point and apply its stop test."""
        x, f, g, hess, radius, active, converged, iterations = state
        gf, vec, curv, gt, gt2, done = self.model(x, f, g, hess)
        converged = converged | (active & done)
        active = active & ~converged
        return x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2

    def _iteration(self, state: _State, cand_problem: MPCProblem, stencil_problem: MPCProblem) -> _State:
        """One iteration for all rows; frozen rows (not active) keep their state."""
        x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2 = state
        r, d = x.shape
        cand, radii = self.candidates(x, g, gt, gt2, curv, vec, radius, active)
        k = cand.shape[1]
        fc = self._value(cand.reshape(r * k, d), cand_problem).view(r, k)
        best, acc, radius = self.select(x, f, gf, curv, vec, cand, fc, torch.isfinite(fc), radii, radius, active)
        pick = cand.gather(1, best[..., None].expand(-1, 1, d))[:, 0]
        x_new = torch.where(acc[:, None], pick, x)
        f2, g2, h2 = self._fgh(x_new, stencil_problem)
        ok = acc & torch.isfinite(f2) & finite_rows(g2) & finite_rows(h2)
        x = torch.where(ok[:, None], x_new, x)
        f = torch.where(ok, f2, f)
        g = torch.where(ok[:, None], g2, g)
        hess = torch.where(ok[:, None, None], h2, hess)
        iterations = iterations + active.long()
        converged = converged | (active & ~ok & (radius < 1e-9))
        active = active & ~converged
        return self._start((x, f, g, hess, radius, active, converged, iterations))

    # ------------------------------------------------------------------ driver (eager)
    def final_evaluation(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        with torch.no_grad():
            return self._compiled()[2](_contiguous(problem), _dense(plan))

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        fgh, start, _, iterate = self._compiled()
        r, d = z0.shape
        problem = _contiguous(problem)
        stencil_problem = problem.repeat_interleave(d + 1)
        cand_problem = problem.repeat_interleave(self.n_candidates)
        with torch.no_grad():

            def first(xx: torch.Tensor) -> _State:
                counter[0] += 1
                return fgh(xx, stencil_problem)

            x, f, g, hess, finite = self.first_point(first, _dense(z0).clamp(-1.0, 1.0))
            radius = torch.full_like(f, self.initial_step)
            iterations = torch.zeros(r, dtype=torch.long, device=x.device)
            state = start((x, f, g, hess, radius, finite.clone(), ~finite, iterations))
            for _ in range(self.max_iter):
                if not bool(state[5].any()):
                    break
                state = iterate(state, cand_problem, stencil_problem)
                counter[0] += 1
        return Optimum(state[0], state[1], state[7], state[6])
