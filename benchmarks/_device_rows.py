"""Batched solves on a device: ``benchmarks/solver.py --device cuda`` (issue 23).

B distinct problems (``distinct_problems``: perturbed recorded S2 states, each its own warm start)
solved in one call by the default solver with the objective, the model and the problems on
``--device``; problems per second against B (``--batches``, default up to 16,384), timed after a
warm-up call on the same B (CUDA: synchronised before and after). The CPU works too (the same
code path, fewer problems per second). Writes ``benchmarks/results/solver_device.json``.
"""

from __future__ import annotations

import time

import torch
from _common import print_table, write_json

from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import ProjectedGaussNewton


def _problem_to(problem: MPCProblem, device: torch.device) -> MPCProblem:
    obs = problem.obstacles
    moved = Obstacles(*(None if x is None else x.to(device) for x in
                        (obs.sphere_centers, obs.sphere_radii, obs.box_centers, obs.box_half_extents)))
    return MPCProblem(problem.theta.to(device), problem.theta_prev.to(device), problem.desired.to(device), moved,
                      *(None if x is None else x.to(device) for x in
                        (problem.u_prev, problem.output_offset, problem.input_offset)))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def device_rows(states: dict, obj: MPCObjective, u_max: torch.Tensor, device: str, batches: list[int],
                command: str) -> list[dict[str, object]]:
    """Print and write the rows (B, seconds per call, problems/s, median cost) on ``device``."""
    from solver import distinct_problems

    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("benchmarks/solver.py: --device cuda needs a CUDA device (torch.cuda.is_available() is False)")
    solver = ProjectedGaussNewton(obj.to(dev), u_max.to(dev)).to(dev)
    rows: list[dict[str, object]] = []
    for b in batches:
        problem, warm = distinct_problems(states, b)
        problem, warm = _problem_to(problem, dev), warm.to(dev)
        solver.solve(problem, warm)  # warm-up (kernels, caches) on this B
        _sync(dev)
        t0 = time.perf_counter()
        res = solver.solve(problem, warm)
        _sync(dev)
        dt = time.perf_counter() - t0
        rows.append({"device": str(dev), "B": b, "call_s": dt, "problems_per_s": b / dt,
                     "median_cost": float(res.cost.median()), "fallbacks": int(res.fallback.sum())})
        print_table(rows[-1:], list(rows[-1]))
    print()
    print_table(rows, list(rows[0]))
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu"
    print(f"JSON: {write_json('solver_device', {'device': name, 'rows': rows, 'command': command})}")
    return rows
