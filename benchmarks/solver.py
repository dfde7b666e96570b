"""NMPC solver speed and quality (issue 11): the shooting solvers against scipy SLSQP.

    .venv/bin/python benchmarks/solver.py                  # everything, wall-clock medians
    .venv/bin/python benchmarks/solver.py --cpu-time       # thread CPU time (on a shared machine)
    .venv/bin/python benchmarks/solver.py --quick          # 20 problems, B = 256, no sweep
    .venv/bin/python benchmarks/solver.py --no-compile     # skip the compiled solver
    .venv/bin/python benchmarks/solver.py --quick --mppi   # MPPI against pgn (benchmarks/_mppi_rows.py)
    .venv/bin/python benchmarks/solver.py --codegen-tune   # pgn_codegen's settings, on other problems
    .venv/bin/python benchmarks/solver.py --device cuda    # batched pgn on a GPU, B up to 16,384

Problems: states along scenario S2 (rectangle path, static cube A, the moving sphere of docs/model.md#scenarios
[50]-[51] with τ = t − 10), recorded from a closed loop in which the oracle model drives the
plant with the shooting solver; each problem carries that run's previous plan as warm start and
the true future sphere centres as its forecast. The recording is cached in
``benchmarks/results/solver_s2_states.pt`` (``--regen`` redoes it). The model is the learned one
(the packaged checkpoint), N_P = 5, N_C = 2, one torch thread.

Figures (all in one run; SLSQP in the same process as the shooting solvers):

1. every problem solved alone (B = 1) by each solver from the same warm start: median and p95
   time, median cost, the median-cost ratio and the speed-up against SLSQP, the share of
   problems within 1e-4 of SLSQP's cost;
2. the cold compile time of the compiled solvers: the first solve in a fresh process whose
   ``TORCHINDUCTOR_CACHE_DIR`` (``pgn_compiled``) or ``NNMPC_CODEGEN_CACHE`` (``pgn_codegen``) is
   an empty temporary directory (wall clock: both compile in worker processes);
3. one batched solve of B distinct problems (default 1024) by pgn and by pgn_codegen: the
   recorded states with perturbed angles, velocities, sphere phases, previous inputs and warm
   starts, each problem its own; problems per second, and the batched costs against the same
   problems solved one by one;
4. solve time against N_P (N_C = 2);
5. a profile of one solve of the default solver: where the time goes.

Each solver is one entry of :data:`SOLVERS` (name → constructor on the objective).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable

import numpy as np
import torch
from _common import RESULTS, print_table, setup, write_json

from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Obstacles, hold_plan
from nnmpc.mpc.solvers import (
    SLSQP,
    CodegenGaussNewton,
    CompiledProjectedGaussNewton,
    CompiledProjectedNewton,
    ProjectedGaussNewton,
    ProjectedNewton,
    Solver,
)
from nnmpc.predictors.oracle import OraclePredictor
from nnmpc.robot import Plant, build_robot
from nnmpc.scenarios.trajectories import CUBE_A, PAPER_SPHERE_RADIUS, paper_sphere_center, rectangle_path

F64 = torch.float64
T = 0.5
STATES = RESULTS / "solver_s2_states.pt"
DEFAULT = "pgn"
COMPILED = "pgn_compiled"
CODEGEN = "pgn_codegen"
SLSQP_NAME = "slsqp"

#: the solvers compared: name → constructor (objective, u_max) → Solver
SOLVERS: dict[str, Callable[[MPCObjective, torch.Tensor], Solver]] = {
    SLSQP_NAME: lambda obj, u: SLSQP(obj, u),
    DEFAULT: lambda obj, u: ProjectedGaussNewton(obj, u),
    COMPILED: lambda obj, u: CompiledProjectedGaussNewton(obj, u),
    CODEGEN: lambda obj, u: CodegenGaussNewton(obj, u),
    "pnewton": lambda obj, u: ProjectedNewton(obj, u),
    "pnewton_compiled": lambda obj, u: CompiledProjectedNewton(obj, u),
}
COMPILED_SOLVERS = {COMPILED, "pnewton_compiled", CODEGEN}
MPPI_SOLVERS = {"mppi": "torch", "mppi_package": "pytorch_mppi"}  # conf/solver/mppi.yaml, per engine


def _mppi_solver(engine: str) -> Callable[[MPCObjective, torch.Tensor], Solver]:
    def build(obj: MPCObjective, u: torch.Tensor) -> Solver:
        from _mppi_rows import mppi

        return mppi(obj, u, engine=engine)
    return build


SOLVERS.update({name: _mppi_solver(engine) for name, engine in MPPI_SOLVERS.items()})


# ----------------------------------------------------------------------------- problems
def s2_problem(theta, theta_prev, t, n_p: int, u_prev=None) -> MPCProblem:
    """S2 problems at times t (B,): desired path points and true sphere centres at t + jT."""
    t = torch.as_tensor(t, dtype=F64).reshape(-1)
    tj = t[:, None] + T * torch.arange(1, n_p + 1, dtype=F64)
    obs = Obstacles(
        paper_sphere_center(tj)[:, :, None],
        torch.tensor([PAPER_SPHERE_RADIUS], dtype=F64),
        torch.tensor([CUBE_A.center], dtype=F64)[None],
        torch.tensor([CUBE_A.half_extents], dtype=F64),
    )
    return MPCProblem(theta, theta_prev, rectangle_path(tj), obs, u_prev)


def record_states(robot, seconds: float = 110.0) -> dict[str, torch.Tensor]:
    """Closed loop on S2 with the oracle model (N_P = 5, N_C = 2, pnewton ≤ 8 iterations)."""
    plant = Plant(robot, T, 10)
    oracle = OraclePredictor(robot, T, substeps=1, plant=plant)
    cost = paper_cost(CostContext.of(robot, T))
    solver = ProjectedNewton(MPCObjective(oracle, robot.kinematics, cost, 5, 2), robot.u_max, max_iter=8)
    theta = plant.reset()
    prev, plan = theta.clone(), None
    rows: dict[str, list] = {k: [] for k in ("t", "theta", "theta_prev", "theta_dot", "warm")}
    for k in range(int(round(seconds / T))):
        t = k * T
        warm = torch.zeros(1, 2, robot.n_joints, dtype=F64) if plan is None else plan
        for key, v in (("t", torch.tensor([t])), ("theta", theta), ("theta_prev", prev),
                       ("theta_dot", plant.theta_dot.clone()), ("warm", warm)):
            rows[key].append(v)
        res = solver.solve(s2_problem(theta, prev, t, 5, warm[:, 0]), plan)
        plan, prev = res.plan, theta
        theta = plant.step(res.u)
    return {k: torch.cat(v) for k, v in rows.items()}


def load_states(robot, regen: bool) -> dict[str, torch.Tensor]:
    if STATES.exists() and not regen:
        return torch.load(STATES)
    t0 = time.perf_counter()
    states = record_states(robot)
    RESULTS.mkdir(parents=True, exist_ok=True)
    torch.save(states, STATES)
    print(f"recorded {len(states['t'])} S2 states in {time.perf_counter() - t0:.1f} s -> {STATES}")
    return states


class Problems:
    """Problem i of the recorded states for a given N_P, N_C (its warm start: the recorded plan)."""

    def __init__(self, states: dict[str, torch.Tensor]):
        self.s = states

    def problem(self, i: int, n_p: int) -> MPCProblem:
        s = self.s
        return s2_problem(s["theta"][i : i + 1], s["theta_prev"][i : i + 1], s["t"][i : i + 1], n_p,
                          s["warm"][i : i + 1, 0])

    def warm(self, i: int, n_c: int) -> torch.Tensor:
        w = self.s["warm"][i : i + 1]
        return hold_plan(w, n_c) if n_c >= w.shape[1] else w[:, :n_c]


def distinct_problems(states: dict[str, torch.Tensor], count: int, seed: int = 0, n_p: int = 5
                      ) -> tuple[MPCProblem, torch.Tensor]:
    """``count`` distinct problems with their own warm starts: recorded state ``i mod 220`` with
    θ(k) moved by N(0, 0.02 rad), θ(k−1) by N(0, 0.005 rad) more, the sphere's phase by
    U(−2, 2) s, the previous input by N(0, 1 V) and the warm start by N(0, 1.5 V) (clipped to
    ±24 V)."""
    g = torch.Generator().manual_seed(seed)
    n = states["theta"].shape[0]
    rows = torch.arange(count) % n
    theta = states["theta"][rows] + 0.02 * torch.randn(count, 4, generator=g, dtype=F64)
    theta_prev = theta - (states["theta"][rows] - states["theta_prev"][rows]) \
        + 0.005 * torch.randn(count, 4, generator=g, dtype=F64)
    t = states["t"][rows].to(F64)
    problem = s2_problem(theta, theta_prev, t, n_p, None)
    sph_t = t + 4.0 * torch.rand(count, generator=g, dtype=F64) - 2.0
    tj = sph_t[:, None] + T * torch.arange(1, n_p + 1, dtype=F64)
    problem.obstacles.sphere_centers = paper_sphere_center(tj)[:, :, None]
    warm = (states["warm"][rows] + 1.5 * torch.randn(count, 2, 4, generator=g, dtype=F64)).clamp(-24.0, 24.0)
    problem.u_prev = (states["warm"][rows, 0] + torch.randn(count, 4, generator=g, dtype=F64)).clamp(-24.0, 24.0)
    return problem, warm


def model_and_objective(robot, n_p: int = 5, n_c: int = 2):
    from nnmpc.predictors.checkpoint import load_default_predictor

    model = load_default_predictor(dtype=F64, robot=robot, sample_time=T)
    return model, MPCObjective(model, robot.kinematics, paper_cost(CostContext.of(robot, T)), n_p, n_c)


# ----------------------------------------------------------------------------- measurement
def _p95(x: list[float]) -> float:
    return float(np.percentile(np.asarray(x), 95))


def run_solver(solver: Solver, probs: Problems, idx: list[int], n_p: int, n_c: int, clock) -> dict[str, list]:
    solver.solve(probs.problem(idx[0], n_p), probs.warm(idx[0], n_c))  # warm-up (and compile)
    out: dict[str, list] = {"time": [], "cost": [], "evals": [], "iterations": []}
    for i in idx:
        problem, warm = probs.problem(i, n_p), probs.warm(i, n_c)
        t0 = clock()
        res = solver.solve(problem, warm)
        out["time"].append(clock() - t0)
        out["cost"].append(float(res.cost))
        out["evals"].append(float(res.evaluations))
        out["iterations"].append(float(res.iterations))
    return out


def summarize(name: str, n_p: int, n_c: int, r: dict, ref: dict | None) -> dict[str, object]:
    row: dict[str, object] = {
        "solver": name, "N_P": n_p, "N_C": n_c, "n": len(r["time"]),
        "median_ms": 1e3 * statistics.median(r["time"]), "p95_ms": 1e3 * _p95(r["time"]),
        "median_cost": statistics.median(r["cost"]), "mean_evals": statistics.mean(r["evals"]),
    }
    if ref is not None:
        row["speedup_vs_slsqp"] = statistics.median(ref["time"]) / statistics.median(r["time"])
        row["cost_ratio_vs_slsqp"] = statistics.median(r["cost"]) / statistics.median(ref["cost"])
        rel = np.asarray(r["cost"]) / np.asarray(ref["cost"]) - 1.0
        row["share_within_1e-4"] = float(np.mean(rel <= 1e-4))
        row["worst_rel_cost"] = float(rel.max())
    return row


def compile_probe(args: argparse.Namespace) -> None:
    """(In a fresh process with an empty inductor cache.) Time the compiled solver's first solve
    and print it as JSON."""
    setup(1)
    robot = build_robot()
    states = load_states(robot, False)
    _, obj = model_and_objective(robot)
    probs = Problems(states)
    solver = SOLVERS[args.compile_probe](obj, robot.u_max)
    t0 = time.perf_counter()
    solver.solve(probs.problem(0, 5), probs.warm(0, 2))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver.solve(probs.problem(1, 5), probs.warm(1, 2))
    print(json.dumps({"solver": args.compile_probe, "compile_s": first, "second_solve_s": time.perf_counter() - t0}))


def cold_compile(name: str) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache, "NNMPC_CODEGEN_CACHE": cache}
        out = subprocess.run([sys.executable, __file__, "--compile-probe", name], env=env, capture_output=True,
                             text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


class _OpCounter(torch.utils._python_dispatch.TorchDispatchMode):
    """Counts dispatched ATen ops (views included) under a mode."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: Counter[str] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops[func.overloadpacket.__name__] += 1
        return func(*args, **(kwargs or {}))


def profile_solve(solver: ProjectedGaussNewton, problem: MPCProblem, warm: torch.Tensor, clock,
                  repeats: int = 50) -> dict[str, float]:
    """Where the time of one default solve (B = 1) goes: the whole solve, the first evaluation,
    one iteration (its candidates' evaluation with derivatives + the step's own work) from the
    first point, that evaluation split into the model's jets, the kinematics, the Jacobians and
    distances and the cost, and the ATen ops dispatched by each (views included: at these sizes
    the time is ~3.5 µs per op whatever the op). Measured alone, each part as from the first
    point (an evaluation whose candidates meet the cube adds the box's penetration branch)."""
    def med(fn: Callable[[], object]) -> float:
        for _ in range(3):
            fn()
        samples = []
        for _ in range(repeats):
            t0 = clock()
            fn()
            samples.append(clock() - t0)
        return 1e3 * statistics.median(samples)

    def ops(fn: Callable[[], object]) -> int:
        with torch.no_grad(), _OpCounter() as c:
            fn()
        return sum(c.ops.values())

    obj = solver.objective
    res = solver.solve(problem, warm)
    s, k = solver.multi_start, solver._factors.shape[0]
    rows = problem.repeat_interleave(s)
    z0 = solver.starts(res.plan)
    seed = solver.plan_tangent()
    cand = rows.repeat_interleave(k)
    plan = solver.to_plan(z0.repeat_interleave(k, 0))
    state, _, _ = solver.first_evaluation(rows, z0, seed)
    model, kin = obj.model, obj.rollout.kinematics
    inputs = hold_plan(plan, obj.horizon)
    d_in = torch.cat([seed, seed[:, -1:].expand(-1, obj.horizon - obj.control_horizon, -1, -1)], 1)
    pred, jet = obj.rollout.jet(cand, plan, seed)
    q = pred.theta.reshape(-1, obj.n_joints)
    parts: dict[str, Callable[[], object]] = {
        "solve": lambda: solver.solve(problem, warm),
        "first_evaluation": lambda: solver.first_evaluation(rows, z0, seed),
        "iteration": lambda: solver.iteration(state, cand, seed),
        "evaluation": lambda: obj.second_order(cand, plan, seed),
        "model_jet": lambda: model.rollout_jet(cand.theta, cand.theta_prev, inputs, d_in, u_prev=cand.u_prev),
        "kinematics": lambda: kin.capsule_segments(q, kin.frames(q)),
        "rollout_jet": lambda: obj.rollout.jet(cand, plan, seed),
        "cost_second_order": lambda: obj.cost.second_order(pred, jet),
    }
    out: dict[str, float] = {"evaluations": float(res.evaluations), "rows_per_evaluation": float(s * k)}
    for name, fn in parts.items():
        out[f"{name}_ms"] = med(fn)
        out[f"{name}_ops"] = float(ops(fn))
    out["jacobians_distances_ms"] = out["rollout_jet_ms"] - out["model_jet_ms"] - out["kinematics_ms"]
    out["jacobians_distances_ops"] = out["rollout_jet_ops"] - out["model_jet_ops"] - out["kinematics_ops"]
    out["step_logic_ms"] = out["iteration_ms"] - out["evaluation_ms"]
    out["step_logic_ops"] = out["iteration_ops"] - out["evaluation_ops"]
    out["us_per_op"] = 1e3 * out["solve_ms"] / out["solve_ops"]
    return out


# ----------------------------------------------------------------------------- MPPI
def add_mppi_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--mppi", action="store_true",
                    help="only MPPI against pgn on the same problems (benchmarks/_mppi_rows.py; "
                         "pip install -e '.[mppi]')")
    ap.add_argument("--mppi-tune", choices=sorted(MPPI_SOLVERS.values()), default=None,
                    help="tune MPPI (this engine) on other S2 states than the reported ones")
    ap.add_argument("--mppi-tune-loop", choices=["paper4dof", "panda"], default=None,
                    help="tune MPPI on a closed loop: S1's first 40 s (paper4dof) or panda_path's first 10 s "
                         "(panda); the reported loops are S2 and panda_dynamic")
    ap.add_argument("--mppi-closed-loop", action="store_true",
                    help="S2 and panda_dynamic closed loops with pgn and mppi (after the --mppi figures if given)")


def mppi_figures(args: argparse.Namespace, obj: MPCObjective, u_max: torch.Tensor, probs: Problems, idx: list[int],
                 n_states: int, clock: Callable[[], float]) -> bool:
    """The MPPI figures when asked for (``--mppi``, ``--mppi-tune``, ``--mppi-tune-loop``,
    ``--mppi-closed-loop``; benchmarks/_mppi_rows.py); True when they were the run."""
    if not (args.mppi or args.mppi_tune or args.mppi_tune_loop or args.mppi_closed_loop):
        return False
    from _mppi_rows import closed_loop, mppi_rows, tune, tune_closed_loop, tuning_indices

    command = "python benchmarks/solver.py " + " ".join(sys.argv[1:])
    if args.mppi_tune_loop:
        tune_closed_loop(command, args.mppi_tune_loop)
        return True
    if args.mppi_tune:
        tune(obj, u_max, probs, tuning_indices(n_states, idx), clock, engine=args.mppi_tune)
        return True
    if args.mppi:
        print(f"{len(idx)} S2 problems, N_P = 5, N_C = 2, learned model; MPPI against pgn; clock: "
              f"{'thread CPU time' if args.cpu_time else 'wall'}")
        mppi_rows(obj, u_max, probs, idx, clock, command)
    if args.mppi_closed_loop:
        print("\nclosed loop (one run each, this process):")
        closed_loop(command)
    return True


# ----------------------------------------------------------------------------- main
def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", type=int, default=100, help="problems at N_P = 5, N_C = 2")
    ap.add_argument("--solvers", nargs="+", default=[SLSQP_NAME, DEFAULT, COMPILED, CODEGEN, "pnewton"],
                    choices=sorted(SOLVERS), help="solvers of figure 1 (SLSQP is always the reference)")
    ap.add_argument("--batch", type=int, default=None,
                    help="distinct problems in the batched solve (default 1024, 256 with --quick)")
    ap.add_argument("--batch-check", type=int, default=32, help="of them, solved one by one to compare")
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20, 50])
    ap.add_argument("--sweep-problems", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="20 problems, B = 256, no N_P sweep, no cold compile")
    ap.add_argument("--no-compile", action="store_true", help="skip the compiled solvers")
    ap.add_argument("--cpu-time", action="store_true",
                    help="time with time.thread_time() (CPU time of this thread: robust on a shared machine)")
    ap.add_argument("--regen", action="store_true", help="re-record the S2 states")
    ap.add_argument("--compile-probe", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--casadi", action="store_true",
                    help="also the CasADi IPOPT/SQP rows (benchmarks/_casadi_rows.py; pip install -e '.[bench]')")
    ap.add_argument("--casadi-only", action="store_true", help="only the CasADi rows")
    ap.add_argument("--device", default=None,
                    help="only the batched default solver on this device (cuda, cuda:N, cpu) against --batches")
    ap.add_argument("--batches", default="256,1024,4096,16384", help="B of --device (comma-separated)")
    ap.add_argument("--codegen-tune", action="store_true",
                    help="pgn_codegen's iteration settings on 30 perturbed problems (not the reported ones)")
    add_mppi_arguments(ap)
    return ap.parse_args()


def batched_row(states: dict, obj, u_max, b: int, batch_check: int, clock, name: str = DEFAULT
                ) -> dict[str, object]:
    """B distinct problems in one call, and the first ``batch_check`` of them one by one."""
    problem, warm = distinct_problems(states, b)
    solver = SOLVERS[name](obj, u_max)
    small, small_warm = problem.select(slice(0, 8)), warm[:8]
    solver.solve(small, small_warm)
    t0 = clock()
    res = solver.solve(problem, warm)
    t_batch = clock() - t0
    n_check = min(batch_check, b)
    looped = torch.cat([solver.solve(problem.select(i), warm[i : i + 1]).cost for i in range(n_check)])
    return {
        "solver": f"{name} batched", "B": b, "batch_call_s": t_batch, "problems_per_s": b / t_batch,
        "median_cost": float(res.cost.median()), "evaluations": res.evaluations,
        "looped_max_rel_diff": float(((res.cost[:n_check] - looped).abs() / looped).max()),
        "fallbacks": int(res.fallback.sum()),
    }


def sweep(robot, probs: Problems, n_states: int, args: argparse.Namespace, u_max, clock) -> list[dict[str, object]]:
    """The default solver's time against N_P (N_C = 2)."""
    sweep_idx = np.linspace(0, n_states - 1, args.sweep_problems).round().astype(int).tolist()
    rows = []
    for n_p in args.horizons:
        _, o = model_and_objective(robot, n_p, 2)
        r = run_solver(SOLVERS[DEFAULT](o, u_max), probs, sweep_idx, n_p, 2, clock)
        rows.append(summarize(DEFAULT, n_p, 2, r, None))
    base = rows[0]["median_ms"] if rows and rows[0]["N_P"] == 5 else None
    for row in rows:
        if base:
            row["time_vs_np5"] = row["median_ms"] / base  # type: ignore[operator]
            row["linear_would_be"] = row["N_P"] / 5  # type: ignore[operator]
    return rows


def bars_of(rows: list[dict], compile_rows: list[dict], batch_rows: list[dict[str, object]]) -> dict[str, object]:
    """The issue's bars, true or false."""
    by = {r["solver"]: r for r in rows}
    bars: dict[str, object] = {}
    if DEFAULT in by:
        d = by[DEFAULT]
        bars.update({"default_median_ms_le_10": d["median_ms"] <= 10.0,
                     "default_speedup_ge_8": d["speedup_vs_slsqp"] >= 8.0,  # type: ignore[operator]
                     "default_cost_le_slsqp": d["cost_ratio_vs_slsqp"] <= 1.0 + 1e-6})  # type: ignore[operator]
    if COMPILED in by:
        c = by[COMPILED]
        bars.update({"compiled_median_ms_le_2": c["median_ms"] <= 2.0,
                     "compiled_speedup_ge_40": c["speedup_vs_slsqp"] >= 40.0,  # type: ignore[operator]
                     "compiled_cost_le_slsqp": c["cost_ratio_vs_slsqp"] <= 1.0 + 1e-6})  # type: ignore[operator]
    if CODEGEN in by:
        c = by[CODEGEN]
        bars.update({"codegen_median_ms_le_1": c["median_ms"] <= 1.0,
                     "codegen_speedup_ge_50": c["speedup_vs_slsqp"] >= 50.0,  # type: ignore[operator]
                     "codegen_cost_ratio_le_1.001": c["cost_ratio_vs_slsqp"] <= 1.001})  # type: ignore[operator]
    for cr in compile_rows:
        if cr["solver"] == COMPILED:
            bars["cold_compile_le_30_s"] = cr["compile_s"] <= 30.0  # type: ignore[operator]
        if cr["solver"] == CODEGEN:
            bars["codegen_cold_compile_le_10_s"] = cr["compile_s"] <= 10.0  # type: ignore[operator]
    for row in batch_rows:
        bars[f"{row['solver']}_B{row['B']}_ge_2000_per_s"] = row["problems_per_s"] >= 2000.0  # type: ignore[operator]
    return bars


def report(rows: list[dict], compile_rows: list[dict], batch_rows: list[dict[str, object]], sweep_rows: list[dict],
           prof: dict) -> None:
    print_table(rows, ["solver", "n", "median_ms", "p95_ms", "median_cost", "cost_ratio_vs_slsqp",
                       "speedup_vs_slsqp", "share_within_1e-4", "worst_rel_cost", "mean_evals"])
    if compile_rows:
        print("\ncold compile (fresh process, empty compile caches, wall clock):")
        print_table(compile_rows, ["solver", "compile_s", "second_solve_s"])
    print()
    print_table(batch_rows, list(batch_rows[0]))
    if sweep_rows:
        print("\nsolve time against N_P (N_C = 2):")
        print_table(sweep_rows, ["solver", "N_P", "median_ms", "p95_ms", "time_vs_np5", "linear_would_be"])
    print(f"\nprofile of one {DEFAULT} solve (B = 1, {int(prof['rows_per_evaluation'])} rows per evaluation), ms "
          "and ATen ops (views included):")
    keys = [k[:-3] for k in prof if k.endswith("_ms")]
    print_table([{"part": k, "ms": prof[f"{k}_ms"], "ops": prof.get(f"{k}_ops", "")} for k in keys],
                ["part", "ms", "ops"])


def main() -> None:
    args = parse_args()
    if args.compile_probe:
        compile_probe(args)
        return
    setup(1)
    clock = time.thread_time if args.cpu_time else time.perf_counter
    robot = build_robot()
    states = load_states(robot, args.regen)
    probs = Problems(states)
    n_states = states["theta"].shape[0]
    n_main = 20 if args.quick else args.problems
    idx = np.linspace(0, n_states - 1, n_main).round().astype(int).tolist()
    names = [n for n in dict.fromkeys([SLSQP_NAME, *args.solvers])
             if not (args.no_compile and n in COMPILED_SOLVERS)]
    model, obj = model_and_objective(robot)
    u_max = robot.u_max
    if args.casadi or args.casadi_only:
        from _casadi_rows import casadi_rows

        casadi_rows(robot, model, states, Problems, n_main, args.sweep_problems, compile=not args.no_compile,
                    command="python benchmarks/solver.py " + " ".join(sys.argv[1:]))
        if args.casadi_only:
            return
    if args.device:
        from _device_rows import device_rows

        device_rows(states, obj, u_max, args.device, [int(b) for b in args.batches.split(",")],
                    command="python benchmarks/solver.py " + " ".join(sys.argv[1:]))
        return
    if args.codegen_tune:
        from _codegen_rows import codegen_tune

        codegen_tune(states, obj, u_max, clock, command="python benchmarks/solver.py " + " ".join(sys.argv[1:]))
        return
    if mppi_figures(args, obj, u_max, probs, idx, n_states, clock):
        return
    print(f"{n_main} S2 problems, N_P = 5, N_C = 2, learned model; clock: "
          f"{'thread CPU time' if args.cpu_time else 'wall'}")
    # 1. one problem at a time
    results = {name: run_solver(SOLVERS[name](obj, u_max), probs, idx, 5, 2, clock) for name in names}
    ref = results[SLSQP_NAME]
    rows = [summarize(name, 5, 2, r, None if name == SLSQP_NAME else ref) for name, r in results.items()]
    # 2. cold compile, in a fresh process with an empty cache
    compile_rows = [cold_compile(name) for name in names
                    if name in COMPILED_SOLVERS and not args.no_compile and not args.quick]
    # 3. B distinct problems in one call; 4. N_P growth (N_C = 2)
    batch = args.batch or (256 if args.quick else 1024)
    batch_rows = [batched_row(states, obj, u_max, batch, args.batch_check, clock, name)
                  for name in (DEFAULT, CODEGEN) if name == DEFAULT or name in names]
    sweep_rows = [] if args.quick else sweep(robot, probs, n_states, args, u_max, clock)
    # 5. profile of one default solve
    mid = idx[len(idx) // 2]
    default = SOLVERS[DEFAULT](obj, u_max)
    assert isinstance(default, ProjectedGaussNewton)
    prof = profile_solve(default, probs.problem(mid, 5), probs.warm(mid, 2), clock)
    report(rows, compile_rows, batch_rows, sweep_rows, prof)
    bars = bars_of(rows, compile_rows, batch_rows)
    print("\nbars:", bars)
    path = write_json("solver", {
        "clock": "thread_time" if args.cpu_time else "wall", "model": "learned", "rows": rows,
        "cold_compile": compile_rows, "batched": batch_rows, "sweep": sweep_rows, "profile": prof, "bars": bars,
        "command": "python benchmarks/solver.py " + " ".join(sys.argv[1:]),
    })
    print(f"\nJSON: {path}")


if __name__ == "__main__":
    main()
