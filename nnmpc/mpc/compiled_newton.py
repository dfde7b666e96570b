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
import math
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from nnmpc.mpc.objective import Evaluation
from nnmpc.mpc.rollout import MPCProblem, Obstacles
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

    def _free_model(
        self, x: torch.Tensor, f: torch.Tensor, g: torch.Tensor, hess: torch.Tensor
    ) -> _State:
        """Free set, the saddle-free model on it and the stop test (see ``_pnewton``)."""
        s = self.s
        edge = 1.0 - 1e-12
        free = (~(((x >= edge) & (g < 0)) | ((x <= -edge) & (g > 0)))).to(x.dtype)
        gf = g * free
        hf = hess * (free[:, :, None] * free[:, None, :]) + torch.diag_embed(1.0 - free)
        lam, vec = torch.linalg.eigh(hf)
        gt = (gf[:, None, :] @ vec)[:, 0]
        lam = lam.abs()
        curv = lam + s.damping * (1.0 + lam[:, -1:].clamp_min(lam[:, :1]))
        gt2 = gt * gt
        done = (0.5 * (gt2 / curv).sum(-1) <= s.tol * (1.0 + f.abs())) | (
            gf.abs().amax(-1) <= s.gtol
        )
        return gf, vec, curv, gt, gt2, done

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
        gf, vec, curv, gt, gt2, done = self._free_model(x, f, g, hess)
        converged = converged | (active & done)
        active = active & ~converged
        return x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2

    def _iteration(self, state: _State, cand_problem: MPCProblem, stencil_problem: MPCProblem) -> _State:
        """One iteration for all rows; frozen rows (not active) keep their state."""
        s = self.s
        x, f, g, hess, radius, active, converged, iterations, gf, vec, curv, gt, gt2 = state
        r, d = x.shape
        factors = s._radius_factors
        n_r = factors.shape[0]
        radii = radius[:, None] * factors
        mu = torch.zeros_like(radii)
        gk2 = gt2[:, None, :]
        ck = curv[:, None, :]
        for _sec in range(3):  # secular equation for ‖p‖ = Δ (μ stays 0 inside the ball)
            inv = 1.0 / (ck + mu[..., None])
            w = gk2 * inv * inv
            norm2 = w.sum(-1)
            s3 = (w * inv).sum(-1).clamp_min(1e-300)
            mu = mu + (norm2.sqrt() / radii - 1.0).clamp_min(0.0) * norm2 / s3
        pt = -gt[:, None, :] / (ck + mu[..., None])
        cand = (x[:, None] + pt @ vec.transpose(1, 2)).clamp(-1.0, 1.0)
        if s.gradient_candidate:
            x_grad = x - 2.0 * g / g.abs().amax(-1, keepdim=True).clamp_min(1e-300)
            cand = torch.cat([cand, x_grad.clamp(-1.0, 1.0)[:, None]], 1)
            radii = torch.cat([radii, radius[:, None]], 1)
        cand = torch.where(active[:, None, None], cand, x[:, None])
        k = cand.shape[1]
        fc = self._value(cand.reshape(r * k, d), cand_problem).view(r, k)
        s_n = cand - x[:, None]
        st = s_n @ vec
        pred = -((gf[:, None] * s_n).sum(-1) + 0.5 * (ck * st * st).sum(-1))
        ratio = (f[:, None] - fc) / pred.clamp_min(1e-300)
        good = torch.isfinite(fc) & (ratio > 1e-4) & (fc < f[:, None])
        best = torch.where(good, fc, math.inf).argmin(1, keepdim=True)
        acc = active & good.gather(1, best)[:, 0]
        pick = cand.gather(1, best[..., None].expand(-1, 1, d))[:, 0]
        r_best = ratio.gather(1, best)[:, 0]
        rad_best = radii.gather(1, best)[:, 0]
        at_edge = s_n.norm(dim=-1).gather(1, best)[:, 0] >= 0.99 * rad_best
        grow = ((r_best > 0.75) & at_edge & (best[:, 0] < n_r)).to(x.dtype)
        factor = 1.0 + grow - 0.5 * (r_best < 0.25).to(x.dtype)
        new_radius = torch.where(acc, rad_best * factor, 0.25 * radius * factors[0])
        radius = torch.where(active, new_radius.clamp_max(4.0 * s.max_step), radius)
        x_new = torch.where(acc[:, None], pick, x)
        f2, g2, h2 = self._fgh(x_new, stencil_problem)
        ok = acc & torch.isfinite(f2) & torch.isfinite(g2).all(-1) & torch.isfinite(h2).flatten(1).all(-1)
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
        x = x.clamp(-1.0, 1.0)
        with torch.no_grad():
            f, g, hess = self._first(x, stencil_problem)
            counter[0] += 1
            finite = torch.isfinite(f) & torch.isfinite(g).all(-1) & torch.isfinite(hess).flatten(1).all(-1)
            if not bool(finite.all()):  # a start the model cannot evaluate: restart it at 0 V
                x = torch.where(finite[:, None], x, torch.zeros_like(x))
                f2, g2, h2 = self._first(x, stencil_problem)
                counter[0] += 1
                f, g = torch.where(finite, f, f2), torch.where(finite[:, None], g, g2)
                hess = torch.where(finite[:, None, None], hess, h2)
                finite = torch.isfinite(f) & torch.isfinite(g).all(-1) & torch.isfinite(hess).flatten(1).all(-1)
            hess = torch.where(finite[:, None, None], hess, torch.zeros_like(hess))
            g = torch.where(finite[:, None], g, torch.zeros_like(g))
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
