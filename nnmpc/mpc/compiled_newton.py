"""The projected trust-region Newton solver of :mod:`nnmpc.mpc.shooting` as whole-iteration graphs.

``ShootingSolver(..., compile=True)`` (config ``solver.compile=true``) runs ``pnewton`` through
this module. The algorithm is the same as the eager :meth:`ShootingSolver._pnewton` (free set,
saddle-free trust-region Newton steps for K radii, ratio test, radius update, per-problem
convergence), with two changes that only pay off once everything is compiled:

- **one graph per iteration.** Candidate steps (eigendecomposition, secular equation), their
  evaluation, the acceptance test, the new gradient and Hessian and the convergence test are one
  ``torch.compile``-d function. At NMPC sizes the eager solver spends most of its time in per-op
  dispatch (hundreds of ops of a few µs each); the compiled iteration is a handful of fused C++
  loops plus the matrix products and ``eigh``.
- **candidates are evaluated without gradient**, and the gradient and forward-difference Hessian
  (d + 1 stencil rows, gradients from ``torch.func.grad``) only at the accepted point: B·S·K
  forward rows + B·S·(d + 1) gradient rows per iteration instead of B·S·K·(d + 1) gradient rows.

Shapes: R = B·S rows (problems × starts), d = N_C·n decision variables x = u / V_max ∈ [−1, 1]^d,
K trust radii (plus the projected-gradient candidate when enabled).

The first call for a new shape (B, N_P, N_C, obstacle layout) compiles for tens of seconds; the
graphs are cached on disk (``.torch_compile_cache`` inside the project unless
``TORCHINDUCTOR_CACHE_DIR`` is set), so later processes start in seconds. Each new problem is a
new set of input tensors to the same graph: no recompilation per sample. Models whose parameters
change in place (online adaptation) are read afresh at every call.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from nnmpc.mpc.objective import Evaluation
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.shooting import _finite_rows
from nnmpc.robot.plant import COMPILE_CACHE

if TYPE_CHECKING:
    from nnmpc.mpc.shooting import ShootingSolver

__all__ = ["CompiledProjectedNewton"]

_State = tuple[torch.Tensor, ...]
# C++ wrapper code around the kernels: less Python per call (measured 9.3 -> 8.1 ms per solve).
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
        c(problem.voltage_prev),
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


class CompiledProjectedNewton:
    """Projected trust-region Newton on the box with one compiled graph per iteration.

    Args:
        solver: the :class:`~nnmpc.mpc.shooting.ShootingSolver` whose settings (tolerances,
            radii, FD step, damping, V_max) and objective are used.
    """

    def __init__(self, solver: ShootingSolver):
        os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(COMPILE_CACHE))
        _quiet_eigh_fallback()
        self.s = solver
        self._first = torch.compile(self._first_eval, dynamic=False, options=_OPTIONS)
        self._start = torch.compile(self._model, dynamic=False, options=_OPTIONS)
        self._evaluate = torch.compile(self._evaluate_graph, dynamic=False, options=_OPTIONS)
        self._iterate = torch.compile(self._iteration, dynamic=False, options=_OPTIONS)

    # ------------------------------------------------------------------ pieces (traced)
    @property
    def _fd_step(self) -> float:
        s = self.s
        if s.fd_step is not None:
            return s.fd_step
        return 1e-6 if s.dtype == torch.float64 else 1e-2

    def _value(self, x: torch.Tensor, problem: MPCProblem) -> torch.Tensor:
        """J (rows,) at x (rows, d)."""
        obj = self.s.objective
        rows = x.shape[0]
        return obj(problem, self.s.v_max * x.view(rows, obj.control_horizon, obj.n_joints)).total

    def _fgh(self, x: torch.Tensor, stencil_problem: MPCProblem) -> _State:
        """f (R,), exact g (R, d) and the forward-difference Hessian (R, d, d) of the exact
        gradient, from the R·(d + 1) stencil rows; the FD step points into the box."""
        r, d = x.shape
        h = self._fd_step
        step = torch.where(x > 0, -h, h)  # (R, d)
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
        return self.s.objective(problem, plan)

    def evaluate(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """The objective at ``plan`` (B, N_C, n) V (the solver's final evaluation)."""
        return self._evaluate(_contiguous(problem), _dense(plan))

    def _first_eval(self, x: torch.Tensor, stencil_problem: MPCProblem) -> _State:
        return self._fgh(x, stencil_problem)

    def _model(self, state: _State) -> _State:
        """Append the free-set model of the current point and apply its stop test."""
        x, f, g, hess, radius, active, converged, iterations = state
        gf, vec, curv, gt, gt2, done = self.s._pn_model(x, f, g, hess)
        converged = converged | (active & done)
        active = active & ~converged
        return x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2

    def _iteration(self, state: _State, cand_problem: MPCProblem, stencil_problem: MPCProblem) -> _State:
        """One iteration for all rows; frozen rows (not active) keep their state."""
        s = self.s
        x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2 = state
        r, d = x.shape
        cand, radii = s._pn_candidates(x, g, gt, gt2, curv, vec, radius, active)
        k = cand.shape[1]
        fc = self._value(cand.reshape(r * k, d), cand_problem).view(r, k)
        best, acc, radius = s._pn_select(x, f, gf, curv, vec, cand, fc, torch.isfinite(fc), radii, radius, active)
        pick = cand.gather(1, best[..., None].expand(-1, 1, d))[:, 0]
        x_new = torch.where(acc[:, None], pick, x)
        f2, g2, h2 = self._fgh(x_new, stencil_problem)
        ok = acc & torch.isfinite(f2) & _finite_rows(g2) & _finite_rows(h2)
        x = torch.where(ok[:, None], x_new, x)
        f = torch.where(ok, f2, f)
        g = torch.where(ok[:, None], g2, g)
        hess = torch.where(ok[:, None, None], h2, hess)
        iterations = iterations + active.long()
        converged = converged | (active & ~ok & (radius < 1e-9))
        active = active & ~converged
        return self._model((x, f, g, hess, radius, active, converged, iterations))

    # ------------------------------------------------------------------ driver (eager)
    def solve(self, x: torch.Tensor, problem: MPCProblem, counter: list[int]) -> _State:
        """x (R, d) starts, ``problem`` with R rows → x, f, iterations, converged (per row)."""
        s = self.s
        r, d = x.shape
        k = s._radius_factors.shape[0] + int(s.gradient_candidate)
        problem = _contiguous(problem)
        x = _dense(x)
        stencil_problem = problem.repeat_interleave(d + 1)
        cand_problem = problem.repeat_interleave(k)
        with torch.no_grad():

            def first(xx: torch.Tensor) -> _State:
                counter[0] += 1
                return self._first(xx, stencil_problem)

            x, f, g, hess, finite = s._first_point(first, x.clamp(-1.0, 1.0))
            radius = torch.full_like(f, s.initial_step)
            iterations = torch.zeros(r, dtype=torch.long, device=x.device)
            state = self._start((x, f, g, hess, radius, finite.clone(), ~finite, iterations))
            for _ in range(s.max_iter):
                if not bool(state[5].any()):
                    break
                state = self._iterate(state, cand_problem, stencil_problem)
                counter[0] += 1
            x, f, converged, iterations = state[0], state[1], state[6], state[7]
        return x, f, iterations, converged
