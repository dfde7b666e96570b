"""CasADi rows of ``benchmarks/solver.py`` (issue 15): IPOPT and SQP on the same learned model.

Called from ``benchmarks/solver.py --casadi`` (needs ``pip install -e '.[bench]'``). For each
point (N_P = 5, N_C = 2 and N_P = N_C = 10) every solver solves the same recorded S2 problems
(B = 1, the recording's warm start) in one process: SLSQP, the shooting solver (default and
``compile=true``), CasADi IPOPT and CasADi ``sqpmethod`` with qpOASES and with OSQP. Times are
``time.thread_time()`` of each ``solve`` call (CPU time of this thread, so that other work on a
shared machine does not count), medians and p95 over the problems; the CasADi build (symbolic
function, derivatives and ``nlpsol``) is timed apart, and so is the time CasADi itself reports
(``t_proc_total``: the NLP solver and its function evaluations, without nnmpc's packing and final
torch evaluation). Cost ratios are medians over problems of J / J_ref with the same warm start.

A profile of IPOPT at the median problem splits its time into the evaluations of J, ∇J and the
Hessian of the Lagrangian (CasADi's counters) and the rest (IPOPT's own iterations: barrier
updates, the KKT factorisation, line search).
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from _common import print_table, write_json

from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.solvers import SLSQP, CompiledProjectedGaussNewton, ProjectedGaussNewton, ProjectedNewton

T = 0.5
POINTS = ((5, 2), (10, 10))
FUNCTIONS = ("nlp_f", "nlp_grad_f", "nlp_hess_l")


def _p95(x: list[float]) -> float:
    return float(np.percentile(np.asarray(x), 95))


def _timed_run(solver, probs, idx: list[int], n_p: int, n_c: int) -> dict[str, list[float]]:
    """Every problem ``idx`` once (after one warm-up solve): thread time, cost, iterations, and
    for CasADi solvers the time CasADi reports."""
    first = idx[0]
    solver.solve(probs.problem(first, n_p), probs.warm(first, n_c))
    out: dict[str, list[float]] = {"time": [], "cost": [], "iters": [], "core": [], "process": []}
    for i in idx:
        problem, warm = probs.problem(i, n_p), probs.warm(i, n_c)
        t0, p0 = time.thread_time(), time.process_time()
        res = solver.solve(problem, warm)
        out["time"].append(time.thread_time() - t0)
        out["process"].append(time.process_time() - p0)
        out["cost"].append(float(res.cost.sum()))
        out["iters"].append(float(res.iterations.sum()))
        stats = getattr(solver, "last_stats", None)
        if stats:
            out["core"].append(sum(float(s.get("t_proc_total", 0.0)) for s in stats))
    return out


def _row(name: str, n_p: int, n_c: int, r: dict[str, list[float]], refs: dict[str, dict[str, list[float]]]
         ) -> dict[str, Any]:
    row: dict[str, Any] = {
        "solver": name, "N_P": n_p, "N_C": n_c, "n": len(r["time"]),
        "median_ms": 1e3 * statistics.median(r["time"]), "p95_ms": 1e3 * _p95(r["time"]),
        "median_cost": statistics.median(r["cost"]), "mean_iters": statistics.mean(r["iters"]),
        "process_over_thread": sum(r["process"]) / max(sum(r["time"]), 1e-12),
    }
    if r["core"]:
        row["casadi_core_median_ms"] = 1e3 * statistics.median(r["core"])
    for key, ref in refs.items():
        rel = np.asarray(r["cost"]) / np.asarray(ref["cost"])
        row[f"cost_ratio_vs_{key}"] = float(np.median(rel))
        row[f"worst_cost_ratio_vs_{key}"] = float(rel.max())
        row[f"time_vs_{key}"] = statistics.median(r["time"]) / statistics.median(ref["time"])
    return row


def profile_ipopt(solver, problem, warm, repeats: int = 20) -> dict[str, float]:
    """Where one IPOPT solve's time goes (medians over ``repeats`` solves of one problem, ms)."""
    parts: dict[str, list[float]] = {k: [] for k in ("call", "total", *FUNCTIONS)}
    counts: dict[str, float] = {}
    for _ in range(repeats):
        t0 = time.thread_time()
        solver.solve(problem, warm)
        parts["call"].append(time.thread_time() - t0)
        stats = solver.last_stats[0]
        parts["total"].append(float(stats["t_proc_total"]))
        for f in FUNCTIONS:
            parts[f].append(float(stats.get(f"t_proc_{f}", 0.0)))
            counts[f] = float(stats.get(f"n_call_{f}", 0))
        counts["iterations"] = float(stats.get("iter_count", 0))
    med = {k: 1e3 * statistics.median(v) for k, v in parts.items()}
    out = {"solve_call_ms": med["call"], "casadi_total_ms": med["total"], "iterations": counts["iterations"]}
    for f in FUNCTIONS:
        out[f"{f}_ms"] = med[f]
        out[f"{f}_calls"] = counts[f]
        out[f"{f}_us_per_call"] = 1e3 * med[f] / max(counts[f], 1.0)
    out["ipopt_internal_ms"] = med["total"] - sum(med[f] for f in FUNCTIONS)
    out["nnmpc_wrapper_ms"] = med["call"] - med["total"]  # packing p, the final torch evaluation
    nmpc, nlp = solver.symbolic(problem)
    out["nodes_J"] = float(nmpc.function.n_nodes())
    out["nodes_hess_l"] = float(nlp.get_function("nlp_hess_l").n_nodes())
    return out


def casadi_rows(robot, model, states, problems_cls: Callable, n_main: int, n_sweep: int,
                compile: bool = True, command: str = "") -> dict[str, Any]:
    """Run the CasADi comparison; print its tables and write ``benchmarks/results/solver_casadi.json``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # MUMPS/BLAS inside IPOPT: one thread, like torch
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from nnmpc.mpc.solvers import CasadiSolver

    n_states = len(states["t"])
    cost = paper_cost(CostContext.of(robot, T))
    u_max = robot.u_max
    rows: list[dict[str, Any]] = []
    builds: list[dict[str, Any]] = []
    profile: dict[str, float] = {}
    for n_p, n_c in POINTS:
        n_prob = n_main if (n_p, n_c) == (5, 2) else n_sweep
        idx = np.linspace(0, n_states - 1, n_prob).round().astype(int).tolist()
        probs = problems_cls(states)
        obj = MPCObjective(model, robot.kinematics, cost, n_p, n_c)
        runs: dict[str, dict[str, list[float]]] = {}
        refs: dict[str, dict[str, list[float]]] = {}
        print(f"casadi rows: N_P = {n_p}, N_C = {n_c}, {n_prob} problems")
        runs["slsqp"] = refs["slsqp"] = _timed_run(SLSQP(obj, u_max), probs, idx, n_p, n_c)
        runs["pgn (default)"] = refs["shooting"] = _timed_run(ProjectedGaussNewton(obj, u_max), probs, idx, n_p, n_c)
        runs["pnewton"] = _timed_run(ProjectedNewton(obj, u_max), probs, idx, n_p, n_c)
        if compile:
            t0 = time.perf_counter()
            compiled = CompiledProjectedGaussNewton(obj, u_max)
            compiled.solve(probs.problem(idx[0], n_p), probs.warm(idx[0], n_c))
            builds.append({"solver": "pgn compiled", "N_P": n_p, "N_C": n_c,
                           "build_s": time.perf_counter() - t0, "clock": "wall (compiles in worker processes)"})
            runs["pgn compiled"] = refs["compiled"] = _timed_run(compiled, probs, idx, n_p, n_c)
        for name, kw in (("casadi-ipopt", {}), ("casadi-sqpmethod qpoases", {"method": "sqpmethod"}),
                         ("casadi-sqpmethod osqp", {"method": "sqpmethod", "qpsol": "osqp"})):
            solver = CasadiSolver(obj, u_max, **kw)
            t0 = time.thread_time()
            solver.symbolic(probs.problem(idx[0], n_p))
            builds.append({"solver": name, "N_P": n_p, "N_C": n_c, "build_s": time.thread_time() - t0,
                           "clock": "thread CPU"})
            runs[name] = _timed_run(solver, probs, idx, n_p, n_c)
            if name == "casadi-ipopt" and (n_p, n_c) == (5, 2):
                mid = idx[len(idx) // 2]
                profile = profile_ipopt(solver, probs.problem(mid, n_p), probs.warm(mid, n_c))
        rows += [_row(name, n_p, n_c, r, refs) for name, r in runs.items()]
    cols = ["solver", "N_P", "N_C", "n", "median_ms", "p95_ms", "casadi_core_median_ms", "median_cost",
            "mean_iters", "cost_ratio_vs_shooting", "worst_cost_ratio_vs_shooting", "cost_ratio_vs_compiled",
            "cost_ratio_vs_slsqp", "time_vs_shooting", "time_vs_compiled", "time_vs_slsqp"]
    print("\nCasADi against nnmpc (thread CPU time per solve, ms; ratios are medians over problems;\n"
          "vs shooting = vs pgn eager, the default solver):")
    print_table(rows, cols)
    print("\nset-up (CasADi: symbolic J, derivatives, nlpsol; compiled shooting: first solve), s:")
    print_table(builds, ["solver", "N_P", "N_C", "build_s", "clock"])
    print("\nprofile of one IPOPT solve (N_P = 5, N_C = 2, median problem), ms:")
    print_table([profile], list(profile))
    payload = {"rows": rows, "builds": builds, "ipopt_profile": profile, "command": command,
               "clock": "time.thread_time", "torch_threads": torch.get_num_threads()}
    path = write_json("solver_casadi", payload)
    print(f"\nJSON: {path}")
    return payload
