"""MPPI rows of ``benchmarks/solver.py`` (issue 23): the sampling peer against pgn.

Called from ``benchmarks/solver.py --mppi`` (the package engine needs ``pip install -e '.[mppi]'``).
MPPI (``solver=mppi``, both engines, the settings of ``conf/solver/mppi.yaml``) and pgn solve the
same recorded S2 problems (B = 1, the recording's warm start) in one process:

1. each solver's row as in figure 1 (median time, median cost, cost against pgn);
2. anytime curves: every problem solved by MPPI with 1, 2, 3, 4, 6, 8, ... iterations (the same
   draws: a run with i iterations is the first i of a longer one), each run timed;
3. the cost reached at equal time: MPPI with the most iterations whose median time over the
   problems fits in pgn's median time, its cost against pgn's on each problem;
4. the time to reach pgn's cost: per problem, the first run of the curve within 0.1 % of pgn's
   cost (and 0.01 %, 0.001 %), its time (or "not reached" within the longest run); pgn's own curve
   (its iteration cap 0, 1, 2, ...) beside it;
5. with ``--mppi-closed-loop``: ``experiment=paper_fig15`` (S2) and ``experiment=panda_dynamic``
   with ``solver=pgn`` and ``solver=mppi`` in turn, in this process: RMSE, collisions, solve median.

MPPI's settings were tuned on other problems than those reported: ``conf/solver/mppi.yaml``'s on
the S1 closed loop (``--mppi-tune-loop``), :data:`STATIC_TUNED` on recorded S2 states between the
reported ones (``--mppi-tune``, :func:`tuning_indices`), whose pgn median time is the budget.
"""

from __future__ import annotations

import itertools
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _common import print_table, write_json
from hydra.utils import instantiate
from omegaconf import OmegaConf

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.solvers import MPPI, ProjectedGaussNewton, Solver

CONFIG = Path(__file__).resolve().parents[1] / "conf" / "solver" / "mppi.yaml"
#: iteration counts of the anytime curves
ITERATIONS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
#: "reached pgn's cost": within this relative margin (and the tighter ones of the second table)
REACH_RTOL = 1e-3
REACH_TIGHTER = (1e-4, 1e-5)
#: pgn's anytime curve: its iteration cap (no quality-check iterations)
PGN_ITERATIONS = (0, 1, 2, 3, 4, 6, 8)
ENGINES = {"mppi": "torch", "mppi_package": "pytorch_mppi"}  # row name: engine
#: the settings --mppi-tune chose on the 12 tuning states (for the static problems alone: small steps
#: that refine a good warm start; conf/solver/mppi.yaml holds those of the closed-loop tuning)
STATIC_TUNED = {"samples": 32, "temperature": 1e-2, "noise": 0.05, "noise_decay": 0.7, "iterations": 6}
#: the --mppi-tune grid (the engines share it)
TUNE_GRID = {"samples": (16, 32, 64, 128), "temperature": (1e-3, 3e-3, 1e-2), "noise": (0.03, 0.05, 0.1),
             "noise_decay": (1.0, 0.85, 0.7)}


def mppi(obj: MPCObjective, u_max: torch.Tensor, **overrides: Any) -> MPPI:
    """MPPI as ``conf/solver/mppi.yaml`` builds it, with ``overrides``."""
    cfg = OmegaConf.merge(OmegaConf.load(CONFIG), overrides)
    solver = instantiate(cfg)(obj, u_max=u_max)
    assert isinstance(solver, MPPI)
    return solver


def tuning_indices(n_states: int, reported: list[int], count: int = 12) -> list[int]:
    """Recorded states between the reported ones (none of them reported)."""
    out = [i for i in np.linspace(3, n_states - 4, count).round().astype(int).tolist() if i not in set(reported)]
    assert not set(out) & set(reported)
    return out


def _solve_all(solver: Solver, probs: Any, idx: list[int], clock: Callable[[], float]) -> tuple[list, list]:
    solver.solve(probs.problem(idx[0], 5), probs.warm(idx[0], 2))  # warm-up
    times, costs = [], []
    for i in idx:
        problem, warm = probs.problem(i, 5), probs.warm(i, 2)
        t0 = clock()
        res = solver.solve(problem, warm)
        times.append(clock() - t0)
        costs.append(float(res.cost))
    return times, costs


def anytime(obj: MPCObjective, u_max: torch.Tensor, probs: Any, idx: list[int], clock: Callable[[], float],
            iterations: tuple[int, ...] = ITERATIONS, **settings: Any) -> dict[int, tuple[list, list]]:
    """{iterations: (times, costs) over ``idx``} of MPPI with ``settings``."""
    return {it: _solve_all(mppi(obj, u_max, iterations=it, **settings), probs, idx, clock) for it in iterations}


def equal_time(curve: dict[int, tuple[list, list]], ref_costs: list[float], budget: float) -> dict[str, object]:
    """The cost at equal time: the run with the most iterations whose median time fits ``budget``."""
    fits = [it for it, (t, _) in curve.items() if statistics.median(t) <= budget]
    it = max(fits) if fits else min(curve)
    times, costs = curve[it]
    rel = np.asarray(costs) / np.asarray(ref_costs) - 1.0
    return {"iterations": it, "median_ms": 1e3 * statistics.median(times), "fits_budget": bool(fits),
            "cost_ratio_median": float(np.median(rel) + 1.0), "worst_rel_cost": float(rel.max()),
            "share_within_0.1%": float(np.mean(rel <= REACH_RTOL))}


def time_to_reach(curve: dict[int, tuple[list, list]], ref_costs: list[float], ref_times: list[float],
                  rtol: float = REACH_RTOL) -> dict[str, object]:
    """Per problem the time of the first run of the curve within ``rtol`` of pgn's cost (inf where
    none is); the median over problems (inf when fewer than half reach it), the share reached and
    the median ratio to pgn's time on the same problem."""
    its = sorted(curve)
    reach = []
    for p, ref in enumerate(ref_costs):
        t = next((curve[it][0][p] for it in its if curve[it][1][p] <= (1.0 + rtol) * ref), np.inf)
        reach.append(t)
    reach_a = np.asarray(reach)
    longest = float(max(curve[its[-1]][0]))
    med = float(np.median(reach_a))
    ratio = float(np.median(reach_a / np.asarray(ref_times)))
    return {"rtol": rtol, "reach_median_ms": 1e3 * med if np.isfinite(med) else None,
            "reach_text": f"{1e3 * med:.1f} ms" if np.isfinite(med) else f"not reached in {longest:.2f} s",
            "share_reached": float(np.mean(np.isfinite(reach_a))), "longest_run_s": longest,
            "reach_vs_pgn_time_median": ratio if np.isfinite(ratio) else None}


def mppi_rows(obj: MPCObjective, u_max: torch.Tensor, probs: Any, idx: list[int], clock: Callable[[], float],
              command: str, curves: bool = True) -> dict[str, object]:
    """Figures 1-4 of the module docstring on the problems ``idx``; printed and written to
    ``benchmarks/results/solver_mppi.json``."""
    pgn_t, pgn_c = _solve_all(ProjectedGaussNewton(obj, u_max), probs, idx, clock)
    budget = statistics.median(pgn_t)
    rows = [{"solver": "pgn", "n": len(idx), "median_ms": 1e3 * budget, "median_cost": statistics.median(pgn_c),
             "cost_ratio_vs_pgn": 1.0, "share_within_0.1%": 1.0}]
    out: dict[str, object] = {"problems": idx, "pgn": {"times": pgn_t, "costs": pgn_c}}
    variants = {**{name: {"engine": engine} for name, engine in ENGINES.items()},
                "mppi static-tuned": {"engine": "torch", **STATIC_TUNED}}
    for name, settings in variants.items():
        t, c = _solve_all(mppi(obj, u_max, **settings), probs, idx, clock)
        rel = np.asarray(c) / np.asarray(pgn_c) - 1.0
        rows.append({"solver": name, "n": len(idx), "median_ms": 1e3 * statistics.median(t),
                     "median_cost": statistics.median(c), "cost_ratio_vs_pgn": float(np.median(rel) + 1.0),
                     "share_within_0.1%": float(np.mean(rel <= REACH_RTOL)), "worst_rel_cost": float(rel.max())})
    print_table(rows, ["solver", "n", "median_ms", "median_cost", "cost_ratio_vs_pgn", "share_within_0.1%",
                       "worst_rel_cost"])
    out["rows"] = rows
    if curves:
        eq_rows, reach_rows = [], []
        # pgn's own curve (iteration caps, no quality check): when it is within rtol of its result
        pgn_curve = {it: _solve_all(ProjectedGaussNewton(obj, u_max, max_iter=it, extra_iter=0), probs, idx, clock)
                     for it in PGN_ITERATIONS}
        out["pgn_curve"] = {it: {"times": t, "costs": c} for it, (t, c) in pgn_curve.items()}
        curves = {"pgn": pgn_curve}
        for name, settings in variants.items():
            curve = anytime(obj, u_max, probs, idx, clock, **{k: v for k, v in settings.items() if k != "iterations"})
            out[f"{name}_curve"] = {it: {"times": t, "costs": c} for it, (t, c) in curve.items()}
            eq_rows.append({"solver": name, "budget_ms": 1e3 * budget, **equal_time(curve, pgn_c, budget)})
            curves[name] = curve
        for rtol in (REACH_RTOL, *REACH_TIGHTER):
            reach_rows += [{"solver": name, **time_to_reach(curve, pgn_c, pgn_t, rtol)}
                           for name, curve in curves.items()]
        print(f"\ncost at equal time (pgn's median {1e3 * budget:.1f} ms; cost ratio = MPPI / pgn per problem):")
        print_table(eq_rows, ["solver", "budget_ms", "iterations", "median_ms", "cost_ratio_median",
                              "share_within_0.1%", "worst_rel_cost"])
        print(f"\ntime to reach pgn's cost (within rtol of pgn's result per problem; pgn's full solve: median "
              f"{1e3 * budget:.1f} ms; pgn's row: its own iterations, capped at 0, 1, 2, ...):")
        print_table(reach_rows, ["solver", "rtol", "reach_text", "share_reached", "reach_vs_pgn_time_median",
                                 "longest_run_s"])
        out["equal_time"], out["time_to_reach"] = eq_rows, reach_rows
    path = write_json("solver_mppi", {**out, "command": command, "settings": OmegaConf.to_container(
        OmegaConf.load(CONFIG))})
    print(f"\nJSON: {path}")
    return out


def tune(obj: MPCObjective, u_max: torch.Tensor, probs: Any, idx: list[int], clock: Callable[[], float],
         engine: str = "torch") -> list[dict[str, object]]:
    """The --mppi-tune grid on the problems ``idx``: per setting, the cost at pgn's median time
    there (iterations fitted to the budget from the anytime curve), best first (the rule below;
    ``conf/solver/mppi.yaml`` holds the first row)."""
    pgn_t, pgn_c = _solve_all(ProjectedGaussNewton(obj, u_max), probs, idx, clock)
    budget = statistics.median(pgn_t)
    print(f"tuning on {len(idx)} problems {idx}; pgn median {1e3 * budget:.1f} ms")
    rows = []
    keys = list(TUNE_GRID)
    for values in itertools.product(*TUNE_GRID.values()):
        settings = dict(zip(keys, values, strict=True))
        curve = anytime(obj, u_max, probs, idx, clock, iterations=(1, 2, 3, 4, 6, 8, 12), engine=engine, **settings)
        row = {**settings, **equal_time(curve, pgn_c, budget)}
        rows.append(row)
        print(row, flush=True)
    # the rule: settings whose worst problem is within 1 % of pgn first (a stuck solve is a bad
    # closed loop), then the most problems within 0.1 %, then the lowest median cost ratio
    rows.sort(key=lambda r: (r["worst_rel_cost"] > 1e-2, -r["share_within_0.1%"],  # type: ignore[operator]
                             r["cost_ratio_median"]))
    print()
    print_table(rows[:15], [*keys, "iterations", "median_ms", "cost_ratio_median", "share_within_0.1%",
                            "worst_rel_cost"])
    write_json(f"solver_mppi_tune_{engine}", {"problems": idx, "pgn_budget_ms": 1e3 * budget, "rows": rows})
    return rows


#: the --mppi-tune-loop grid: (samples, iterations) pairs of about pgn's solve time, then the rest
LOOP_GRID = {"samples_iterations": ((32, 6), (64, 4), (128, 2)), "noise": (0.2, 0.35, 0.5),
             "temperature": (1e-2, 3e-2, 1e-1), "noise_decay": (0.7, 1.0)}
#: the tuning closed loop: S1 (another experiment than the reported S2), its first 40 s
LOOP_TUNE = ["experiment=paper_fig6", "scenario.duration=40"]
#: the Panda's: panda_path (not the reported panda_dynamic), its first 10 s; σ is a fraction of
#: u_max, and the Panda's useful torques (on top of gravity compensation) are a few % of its efforts
LOOP_GRID_PANDA = {"samples_iterations": ((32, 6),), "noise": (0.005, 0.01, 0.02, 0.05),
                   "temperature": (3e-3, 1e-2, 3e-2, 1e-1), "noise_decay": (0.7,)}
LOOP_TUNE_PANDA = ["experiment=panda_path", "scenario.duration=10"]
#: what --mppi-tune-loop panda chose; the reported panda_dynamic row runs with it
PANDA_OVERRIDES = ["solver.noise=0.01", "solver.temperature=0.03"]


def _loop_metrics(overrides: list[str]) -> dict[str, Any]:
    import nnmpc

    with tempfile.TemporaryDirectory() as tmp:
        res = nnmpc.run([*overrides, "logger.enabled=false", "progress=false"], run_dir=Path(tmp) / "run")
    return res.metrics


def tune_closed_loop(command: str, arm: str = "paper4dof") -> list[dict[str, object]]:
    """The --mppi-tune-loop grid on the S1 closed loop (:data:`LOOP_TUNE`; the Panda's:
    :data:`LOOP_TUNE_PANDA`): RMSE, collisions and the solve median per setting, pgn first; best
    (lowest RMSE without collisions) first."""
    base, grid = (LOOP_TUNE_PANDA, LOOP_GRID_PANDA) if arm == "panda" else (LOOP_TUNE, LOOP_GRID)
    ref = _loop_metrics([*base, "solver=pgn"])
    rows: list[dict[str, object]] = [{"solver": "pgn", "rmse_cm": 100 * ref["tracking_rmse_m"],
                                      "collisions": ref["collisions"],
                                      "solve_ms_median": ref["solve_time_ms"]["median"]}]
    print(rows[0], flush=True)
    for (k, it), sigma, lam, decay in itertools.product(*grid.values()):
        settings = {"samples": k, "iterations": it, "noise": sigma, "temperature": lam, "noise_decay": decay}
        m = _loop_metrics([*base, "solver=mppi", *(f"solver.{key}={v}" for key, v in settings.items())])
        rows.append({"solver": "mppi", **settings, "rmse_cm": 100 * m["tracking_rmse_m"],
                     "collisions": m["collisions"], "solve_ms_median": m["solve_time_ms"]["median"]})
        print(rows[-1], flush=True)
    rows[1:] = sorted(rows[1:], key=lambda r: (r["collisions"] > 0, r["rmse_cm"]))  # type: ignore[operator]
    print_table(rows[:16], ["solver", "samples", "iterations", "noise", "temperature", "noise_decay", "rmse_cm",
                            "collisions", "solve_ms_median"])
    write_json(f"solver_mppi_tune_loop_{arm}", {"rows": rows, "overrides": base, "command": command})
    return rows


#: the closed-loop runs: (row, overrides, MPPI's extra overrides)
CLOSED_LOOP = (("S2", ["experiment=paper_fig15"], []),
               ("panda_dynamic", ["experiment=panda_dynamic"], PANDA_OVERRIDES))


def closed_loop(command: str, solvers: tuple[str, ...] = ("pgn", "mppi")) -> list[dict[str, object]]:
    """Each closed-loop run with each solver in turn (this process, the same hour)."""
    import nnmpc

    rows = []
    for name, overrides, extra in CLOSED_LOOP:
        for solver in solvers:
            mine = extra if solver == "mppi" else []
            with tempfile.TemporaryDirectory() as tmp:
                res = nnmpc.run([*overrides, f"solver={solver}", *mine, "logger.enabled=false", "progress=false"],
                                run_dir=Path(tmp) / "run")
            m = res.metrics
            rows.append({"run": name, "solver": " ".join([solver, *mine]), "rmse_cm": 100 * m["tracking_rmse_m"],
                         "max_cm": 100 * m["tracking_max_m"], "collisions": m["collisions"],
                         "min_clearance_cm": 100 * m["min_clearance_m"] if m.get("min_clearance_m") is not None
                         else None, "solve_ms_median": m["solve_time_ms"]["median"],
                         "solve_ms_p95": m["solve_time_ms"]["p95"], "fallbacks": m.get("solver_fallbacks")})
            print(rows[-1], flush=True)
    print_table(rows, ["run", "solver", "rmse_cm", "max_cm", "collisions", "min_clearance_cm", "solve_ms_median",
                       "solve_ms_p95", "fallbacks"])
    write_json("solver_mppi_closed_loop", {"rows": rows, "command": command})
    return rows
