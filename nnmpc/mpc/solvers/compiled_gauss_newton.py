"""The projected Gauss–Newton of :mod:`nnmpc.mpc.solvers.gauss_newton` as one compiled graph
(``solver=pgn_compiled``).

The whole iteration (free set, eigendecomposition, the K candidates, their evaluation with
derivatives, the ratio test and the state update) is :meth:`ProjectedGaussNewton.iteration`
compiled once with ``torch.compile``; the first evaluation is that same graph called on rows not
yet evaluated (f = +inf: the candidates are the start itself), so a solve is 1 + ``max_iter``
calls of one graph and there is one compile per shape (B, S, N_P, N_C, obstacle layout). The
same iterates as the eager solver up to rounding (the compiled graph always forms the dense
branches the eager code skips when they cannot matter).

Graphs are cached on disk (``.torch_compile_cache`` inside the project unless
``TORCHINDUCTOR_CACHE_DIR`` is set); each new problem is new input tensors to the same graph.
Models whose parameters change in place (online adaptation) are read afresh at every call.
Compiling needs a C++ compiler (inductor's CPU backend).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import torch

from nnmpc.mpc.objective import Evaluation
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum
from nnmpc.mpc.solvers.compiled import _OPTIONS, _contiguous, _dense, _quiet_eigh_fallback
from nnmpc.mpc.solvers.gauss_newton import ProjectedGaussNewton, State, concat_evaluations, select_evaluation
from nnmpc.robot.plant import COMPILE_CACHE

__all__ = ["CompiledProjectedGaussNewton"]


class CompiledProjectedGaussNewton(ProjectedGaussNewton):
    """:class:`~nnmpc.mpc.solvers.gauss_newton.ProjectedGaussNewton` with its iteration as one
    compiled graph (same arguments)."""

    name = "pgn_compiled"
    inference_mode = False  # the graphs are traced and run under no_grad

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._graph: Callable[..., tuple[State, Evaluation]] | None = None  # compiled at the first solve

    def compiled_iteration(self) -> Callable[..., tuple[State, Evaluation]]:
        """The compiled :meth:`~ProjectedGaussNewton.iteration` (compiled at the first call)."""
        if self._graph is None:
            os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(COMPILE_CACHE))
            _quiet_eigh_fallback()
            self._graph = torch.compile(self.iteration, dynamic=False, options=_OPTIONS)
        return self._graph

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        graph = self.compiled_iteration()
        seed = _dense(self.plan_tangent())
        r, d = z0.shape
        k = self._factors.shape[0]
        cand_problem = _contiguous(problem.repeat_interleave(k) if k > 1 else problem)
        x = _dense(z0.clamp(-1.0, 1.0))
        unevaluated = torch.full((r,), math.inf, dtype=x.dtype, device=x.device)
        yes = torch.ones(r, dtype=torch.bool, device=x.device)
        state: State = (x, unevaluated, torch.zeros_like(x), x.new_zeros(r, d, d),
                        torch.full_like(unevaluated, math.nan), yes, ~yes,
                        torch.zeros(r, dtype=torch.long, device=x.device), torch.full((r,), -1, device=x.device))
        evaluations: list[Evaluation] = []
        src = torch.zeros(r, dtype=torch.long, device=x.device)

        def call(state: State) -> State:
            nonlocal src
            state, ev = graph(state, cand_problem, seed)
            counter[0] += 1
            src = torch.where(state[8] >= 0, state[8] + r * k * len(evaluations), src)
            evaluations.append(ev)
            return state

        with torch.no_grad():
            state = call(state)  # evaluates the starts
            spent = 0
            bad = ~torch.isfinite(state[1])
            if bool(bad.any()):  # a start the model cannot evaluate: restart those at zero input
                state = call((torch.where(bad[:, None], torch.zeros_like(state[0]), state[0]), *state[1:]))
                spent = 1  # the other rows made an iteration in that call
                bad = ~torch.isfinite(state[1])  # unevaluable twice: frozen (the result falls back)
                state = (*state[:5], state[5] & ~bad, state[6] | bad, *state[7:])
            for i in range(self.max_iter + self.extra_iter - spent):
                if i == self.max_iter - spent:
                    state = self.quality_check(state)
                if not bool(state[5].any()):
                    break
                state = call(state)
        x, f, _, _, _, _, converged, iterations, _ = state
        return Optimum(x, f, iterations, converged, select_evaluation(concat_evaluations(evaluations), src))
