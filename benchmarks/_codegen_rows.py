"""pgn_codegen's tuning rows of ``benchmarks/solver.py --codegen-tune`` (issue 23).

The iteration settings of :class:`~nnmpc.mpc.solvers.codegen.CodegenOptions` (starts, iteration
cap, the quality check's extra iterations, the first damping) on 30 perturbed S2 problems
(``distinct_problems`` with seed 7: perturbed states, sphere phases, previous inputs and warm
starts), none of which is among the recorded problems that ``benchmarks/solver.py`` reports. Each
setting's median time and its cost against SLSQP (median, p90, worst); pgn's row beside them.
"""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Callable

import numpy as np
import torch
from _common import print_table, write_json

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.solvers import SLSQP, CodegenGaussNewton, ProjectedGaussNewton, Solver

#: the grid: multi_start, max_iter, extra_iter, initial_damping
GRID = list(itertools.product((1, 2), (4, 6, 8), (0, 4, 8), (1e-3, 1e-2, 1e-1)))


def _row(name: str, solver: Solver, problem, warm: torch.Tensor, ref: np.ndarray, clock: Callable[[], float]
         ) -> dict[str, object]:
    solver.solve(problem.select(0), warm[:1])  # warm-up (and build)
    times, costs = [], []
    for i in range(warm.shape[0]):
        t0 = clock()
        res = solver.solve(problem.select(i), warm[i: i + 1])
        times.append(clock() - t0)
        costs.append(float(res.cost))
    ratio = np.asarray(costs) / ref
    return {"setting": name, "median_ms": 1e3 * statistics.median(times), "cost_ratio_median": float(np.median(ratio)),
            "cost_ratio_p90": float(np.percentile(ratio, 90)), "cost_ratio_worst": float(ratio.max())}


def codegen_tune(states: dict, obj: MPCObjective, u_max: torch.Tensor, clock: Callable[[], float],
                 command: str, count: int = 30) -> list[dict[str, object]]:
    """Print and write (``codegen_tune.json``) the grid's rows."""
    from solver import distinct_problems

    problem, warm = distinct_problems(states, count, seed=7)
    slsqp = SLSQP(obj, u_max)
    ref = np.asarray([float(slsqp.solve(problem.select(i), warm[i: i + 1]).cost) for i in range(count)])
    rows = [_row("pgn (default settings)", ProjectedGaussNewton(obj, u_max), problem, warm, ref, clock)]
    for starts, max_iter, extra, damping in GRID:
        solver = CodegenGaussNewton(obj, u_max, multi_start=starts, max_iter=max_iter, extra_iter=extra,
                                    initial_damping=damping)
        rows.append(_row(f"starts {starts}, max_iter {max_iter}, extra {extra}, damping {damping:g}", solver,
                         problem, warm, ref, clock))
    print(f"{count} perturbed S2 problems (seed 7), cost against SLSQP:")
    print_table(rows, list(rows[0]))
    print(f"JSON: {write_json('codegen_tune', {'rows': rows, 'command': command})}")
    return rows
