"""NMPC solver speed and quality (issue 4): autograd shooting against scipy SLSQP.

    .venv/bin/python benchmarks/solver.py                 # everything (model: learned, else oracle)
    .venv/bin/python benchmarks/solver.py --model first-order --problems 100
    .venv/bin/python benchmarks/solver.py --quick         # N_P = 5 only, 20 problems

Problems: states along scenario S2 (rectangle path, static cube A, the moving sphere of SPEC §9
[50]-[51] with τ = t − 10), recorded from a closed loop in which the oracle model drives the
plant with the shooting solver; each problem carries that run's previous plan as warm start and
the true future sphere centres as its forecast. The recording is cached in
``benchmarks/results/solver_s2_states.pt`` (``--regen`` redoes it).

Every problem is solved alone (B = 1) by the shooting solver and by SLSQP (same objective, same
warm start); then all of them in one batched shooting call (B = 256, problems repeated). A
profile splits one solver iteration into rollout, kinematics, distances, cost, backward and the
optimizer's own step. Bars at N_P = 5, N_C = 2: shooting median ≤ 10 ms, ≥ 2× faster than
SLSQP at equal or lower median cost; time growing no faster than linearly in N_P.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from _common import RESULTS, print_table, setup, write_json

from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.models import FirstOrderJointModel
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.oracle import OraclePredictor
from nnmpc.mpc.rollout import MPCProblem, Obstacles, hold_plan
from nnmpc.mpc.solvers import BFGS, LBFGS, SLSQP, Adam, CompiledProjectedNewton, ProjectedNewton, SquashedNewton
from nnmpc.robot import Plant, build_robot
from nnmpc.scenarios.trajectories import (
    CUBE_A,
    PAPER_SPHERE_RADIUS,
    paper_sphere_center,
    rectangle_path,
)

F64 = torch.float64
T = 0.5
STATES = RESULTS / "solver_s2_states.pt"
COMPILED = "pnewton_compiled"
V_MAX = 24.0


# ----------------------------------------------------------------------------- problems
def s2_problem(theta, theta_prev, t: float, n_p: int, voltage_prev=None) -> MPCProblem:
    """The S2 problem at time t: desired path points and true sphere centres at t + jT;
    ``voltage_prev`` V(k−1) for models that take it."""
    tj = t + T * torch.arange(1, n_p + 1, dtype=F64)
    obs = Obstacles(
        paper_sphere_center(tj)[None, :, None],
        torch.tensor([PAPER_SPHERE_RADIUS], dtype=F64),
        torch.tensor([CUBE_A.center], dtype=F64)[None],
        torch.tensor([CUBE_A.half_extents], dtype=F64),
    )
    return MPCProblem(theta, theta_prev, rectangle_path(tj)[None], obs, voltage_prev)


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
        warm = torch.zeros(1, 2, 4, dtype=F64) if plan is None else plan
        for key, v in (
            ("t", torch.tensor([t])),
            ("theta", theta),
            ("theta_prev", prev),
            ("theta_dot", plant.theta_dot.clone()),
            ("warm", warm),
        ):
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


# ----------------------------------------------------------------------------- models
def make_model(name: str, robot):
    if name in ("auto", "learned"):
        try:
            from nnmpc.predictors.checkpoint import load_default_predictor

            return "learned", load_default_predictor(dtype=F64, robot=robot, sample_time=T)
        except (FileNotFoundError, ImportError) as exc:
            if name == "learned":
                raise
            print(f"learned model unavailable ({exc}); using the oracle")
            name = "oracle"
    if name == "oracle":
        return "oracle", OraclePredictor(robot, T, substeps=2)
    if name == "first-order":
        return "first-order", FirstOrderJointModel.paper_motors(T)
    if name == "mlp-untrained":  # the learned model's op count, random weights: timing only
        from nnmpc.predictors.joint_mlp import JointMLPPredictor

        gen = torch.Generator().manual_seed(0)
        return "mlp-untrained", JointMLPPredictor(generator=gen, dtype=F64).freeze_hidden()
    raise ValueError(f"unknown model {name!r}")


class Problems:
    """The recorded states as per-problem solves for a given N_P, N_C."""

    def __init__(self, states, model, indices):
        self.s, self.model, self.idx = states, model, list(indices)

    def problem(self, i: int, n_p: int) -> MPCProblem:
        s = self.s
        if isinstance(self.model, OraclePredictor):
            self.model.observe(s["theta_dot"][i : i + 1])
        return s2_problem(s["theta"][i : i + 1], s["theta_prev"][i : i + 1], float(s["t"][i]), n_p,
                          s["warm"][i : i + 1, 0])

    def warm(self, i: int, n_c: int) -> torch.Tensor:
        w = self.s["warm"][i : i + 1]
        return hold_plan(w, n_c) if n_c >= w.shape[1] else w[:, :n_c]

    def batch(self, rows: list[int], n_p: int, n_c: int) -> tuple[MPCProblem, torch.Tensor]:
        s = self.s
        probs = [
            s2_problem(s["theta"][i : i + 1], s["theta_prev"][i : i + 1], float(s["t"][i]), n_p)
            for i in rows
        ]
        if isinstance(self.model, OraclePredictor):
            self.model.observe(s["theta_dot"][rows])
        obs = Obstacles(
            torch.cat([p.obstacles.sphere_centers for p in probs]),
            probs[0].obstacles.sphere_radii,
            probs[0].obstacles.box_centers,
            probs[0].obstacles.box_half_extents,
        )
        problem = MPCProblem(s["theta"][rows], s["theta_prev"][rows], torch.cat([p.desired for p in probs]), obs,
                             s["warm"][rows, 0])
        return problem, torch.cat([self.warm(i, n_c) for i in rows])


def _p95(x: list[float]) -> float:
    return float(np.percentile(np.asarray(x), 95))


def run_solver(solver, probs: Problems, n_p: int, n_c: int) -> dict[str, list[float]]:
    times, costs, iters = [], [], []
    solver.solve(probs.problem(probs.idx[0], n_p), probs.warm(probs.idx[0], n_c))  # warm-up
    for i in probs.idx:
        problem, warm = probs.problem(i, n_p), probs.warm(i, n_c)
        t0 = time.perf_counter()
        res = solver.solve(problem, warm)
        times.append(time.perf_counter() - t0)
        costs.append(float(res.cost))
        iters.append(float(res.evaluations))
    return {"time": times, "cost": costs, "evals": iters}


def summarize(name: str, n_p: int, n_c: int, r: dict, ref: dict | None) -> dict[str, object]:
    row: dict[str, object] = {
        "solver": name,
        "N_P": n_p,
        "N_C": n_c,
        "n": len(r["time"]),
        "median_ms": 1e3 * statistics.median(r["time"]),
        "p95_ms": 1e3 * _p95(r["time"]),
        "median_cost": statistics.median(r["cost"]),
        "mean_evals": statistics.mean(r["evals"]),
    }
    if ref is not None:
        row["speedup_vs_slsqp"] = statistics.median(ref["time"]) / statistics.median(r["time"])
        row["cost_ratio_vs_slsqp"] = statistics.median(r["cost"]) / statistics.median(ref["cost"])
        rel = np.asarray(r["cost"]) / np.asarray(ref["cost"])
        row["share_within_1pct"] = float(np.mean(rel <= 1.01))
    return row


# ----------------------------------------------------------------------------- profile
def profile_iteration(
    objective: MPCObjective,
    solver: ProjectedNewton,
    problem: MPCProblem,
    warm: torch.Tensor,
    repeats: int = 30,
) -> dict[str, float]:
    """Median ms of the parts of one pnewton iteration (B = 1, N_P = 5, N_C = 2): the batched
    evaluation of C candidates × (d + 1) stencil rows, and the optimizer's own step."""
    from _common import median_time

    from nnmpc.geometry import link_obstacle_distances

    n_c, n = objective.control_horizon, objective.n_joints
    d = n_c * n
    cand = solver.n_candidates
    rows = solver.multi_start * cand * (d + 1)  # what one iteration of this solver evaluates
    big = problem.repeat_interleave(rows)
    x = (warm / V_MAX).repeat_interleave(rows, 0)  # (rows, N_C, n)
    kin, model = objective.rollout.kinematics, objective.model
    volts = hold_plan(V_MAX * x, objective.horizon)
    kw = {"u_prev": big.u_prev} if model.uses_previous_input else {}
    with torch.no_grad():
        theta = model.rollout(big.theta, big.theta_prev, volts, **kw)
        q = theta.reshape(-1, n)
        seg = kin.capsule_segments(q)
        pred = objective.rollout(big, V_MAX * x)
    obs = big.obstacles
    sph = obs.sphere_centers.expand(rows, -1, -1, -1).reshape(-1, obs.sphere_centers.shape[2], 3)

    def fwd_bwd():
        xx = x.clone().requires_grad_(True)
        objective(big, V_MAX * xx).total.sum().backward()

    def fwd():
        with torch.no_grad():
            objective(big, V_MAX * x)

    out = {"rows_per_iteration": float(rows)}
    with torch.no_grad():
        out["rollout_ms"] = 1e3 * median_time(
            lambda: model.rollout(big.theta, big.theta_prev, volts, **kw), repeats
        )
        out["kinematics_ms"] = 1e3 * median_time(
            lambda: kin.capsule_segments(q, kin.frames(q)), repeats
        )
        out["distances_ms"] = 1e3 * median_time(
            lambda: link_obstacle_distances(
                seg,
                kin.capsule_radii,
                sph,
                obs.sphere_radii,
                obs.box_centers,
                obs.box_half_extents,
            ),
            repeats,
        )
        out["cost_ms"] = 1e3 * median_time(lambda: objective.cost(pred), repeats)
    out["forward_ms"] = 1e3 * median_time(fwd, repeats)
    out["forward_backward_ms"] = 1e3 * median_time(fwd_bwd, repeats)
    out["backward_ms"] = out["forward_backward_ms"] - out["forward_ms"]
    # a whole solve with k and k + 4 iterations: the difference / 4 is one iteration
    s_lo = ProjectedNewton(objective, V_MAX, max_iter=2, tol=0.0, gtol=0.0)
    s_hi = ProjectedNewton(objective, V_MAX, max_iter=6, tol=0.0, gtol=0.0)
    t_lo = median_time(lambda: s_lo.solve(problem, warm), max(5, repeats // 3))
    t_hi = median_time(lambda: s_hi.solve(problem, warm), max(5, repeats // 3))
    out["iteration_ms"] = 1e3 * (t_hi - t_lo) / 4
    out["optimizer_step_ms"] = out["iteration_ms"] - out["forward_backward_ms"]
    out["solve_overhead_ms"] = (
        1e3 * t_lo - 2 * out["iteration_ms"]
    )  # set-up, first and final evaluation
    single = problem
    xs = (warm / V_MAX).clone()

    def fwd_bwd_one():
        xx = xs.clone().requires_grad_(True)
        objective(single, V_MAX * xx).total.sum().backward()

    out["forward_backward_one_row_ms"] = 1e3 * median_time(fwd_bwd_one, repeats)
    return out


def profile_compiled(solver: CompiledProjectedNewton, problem: MPCProblem, warm: torch.Tensor,
                     repeats: int = 30) -> dict[str, float]:
    """Median ms of the compiled solver's parts (B = 1): the whole solve, one iteration graph
    (K candidates without gradient + d + 1 gradient rows at the accepted point + the next
    eigendecomposition), the first evaluation, the final evaluation, and the eager rest."""
    from _common import median_time

    fgh, start, _, iterate = solver._compiled()
    res = solver.solve(problem, warm)
    n_iter = float(res.evaluations)
    big = problem.to(dtype=solver.dtype).repeat_interleave(solver.multi_start)
    x0 = solver.starts(res.plan)
    d = x0.shape[1]
    stencil, cand = big.repeat_interleave(d + 1), big.repeat_interleave(solver.n_candidates)
    with torch.no_grad():
        f, g, h = fgh(x0, stencil)
        state = start((x0, f, g, h, torch.full_like(f, solver.initial_step), torch.ones_like(f, dtype=torch.bool),
                       torch.zeros_like(f, dtype=torch.bool), torch.zeros_like(f, dtype=torch.long)))
        out = {
            "compiled_solve_ms": 1e3 * median_time(lambda: solver.solve(problem, warm), repeats),
            "compiled_evaluations": n_iter,
            "compiled_iteration_ms": 1e3 * median_time(lambda: iterate(state, cand, stencil), repeats),
            "compiled_first_eval_ms": 1e3 * median_time(lambda: fgh(x0, stencil), repeats),
            "compiled_final_eval_ms": 1e3 * median_time(lambda: solver.final_evaluation(problem, res.plan), repeats),
        }
    out["compiled_rest_ms"] = out["compiled_solve_ms"] - (
        (n_iter - 1) * out["compiled_iteration_ms"] + out["compiled_first_eval_ms"] + out["compiled_final_eval_ms"])
    return out


# ----------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--model",
        default="auto",
        choices=["auto", "learned", "oracle", "first-order", "mlp-untrained"],
    )
    ap.add_argument("--problems", type=int, default=100, help="problems at N_P = 5, N_C = 2")
    ap.add_argument(
        "--sweep-problems",
        type=int,
        default=None,
        help="problems per point of the N_P sweep (default: --problems, 10 with the oracle)",
    )
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 10, 20, 50])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument(
        "--quick", action="store_true", help="N_P = 5 only, 20 problems, no optimizer comparison"
    )
    ap.add_argument("--no-compile", action="store_true", help="skip the compiled solver (solver=pnewton_compiled)")
    ap.add_argument("--compile-horizons", type=int, nargs="+", default=[5, 10, 20],
                    help="N_P of the sweep that also run compiled (each compiles once, longer for larger N_P)")
    ap.add_argument("--growth-only", action="store_true",
                    help="sweep: N_C = 2 and the shooting solvers only (no SLSQP there)")
    ap.add_argument("--regen", action="store_true", help="re-record the S2 states")
    ap.add_argument("--profile-only", action="store_true", help="print the iteration profile only")
    args = ap.parse_args()
    setup(1)
    robot = build_robot()
    states = load_states(robot, args.regen)
    model_name, model = make_model(args.model, robot)
    n_states = len(states["t"])
    n_main = 20 if args.quick else args.problems
    main_idx = np.linspace(0, n_states - 1, n_main).round().astype(int).tolist()
    n_sweep = args.sweep_problems or (10 if model_name == "oracle" else n_main)
    sweep_idx = np.linspace(0, n_states - 1, n_sweep).round().astype(int).tolist()
    horizons = [5] if args.quick else args.horizons
    print(f"model: {model_name}; {n_main} problems at N_P = 5, N_C = 2; {n_sweep} per sweep point")
    cost = paper_cost(CostContext.of(robot, T))
    rows: list[dict[str, object]] = []
    if args.profile_only:
        probs = Problems(states, model, main_idx)
        i = main_idx[len(main_idx) // 2]
        obj = MPCObjective(model, robot.kinematics, cost, 5, 2)
        prof = profile_iteration(obj, ProjectedNewton(obj, V_MAX), probs.problem(i, 5), probs.warm(i, 2))
        print_table([prof], list(prof))
        return

    def objective(n_p: int, n_c: int) -> MPCObjective:
        return MPCObjective(model, robot.kinematics, cost, n_p, n_c)

    # 1. N_P = 5, N_C = 2: the default shooting solver, the other optimizers, SLSQP
    obj = objective(5, 2)
    probs = Problems(states, model, main_idx)
    ref = run_solver(SLSQP(obj, V_MAX), probs, 5, 2)
    rows.append(summarize("slsqp", 5, 2, ref, None))
    shoot = run_solver(ProjectedNewton(obj, V_MAX), probs, 5, 2)
    rows.append(summarize("pnewton (default)", 5, 2, shoot, ref))
    compiled = None
    if not args.no_compile:
        t0 = time.perf_counter()
        compiled = CompiledProjectedNewton(obj, V_MAX)
        compiled.solve(probs.problem(main_idx[0], 5), probs.warm(main_idx[0], 2))
        compile_s = time.perf_counter() - t0
        rows.append(summarize(COMPILED, 5, 2, run_solver(compiled, probs, 5, 2), ref))
        rows[-1]["compile_s"] = compile_s
    if not args.quick:
        for name, cls, kw in [
            ("pnewton ms=1", ProjectedNewton, {"multi_start": 1, "max_iter": 10}),
            ("pnewton ms=3", ProjectedNewton, {"multi_start": 3, "max_iter": 10}),
            ("newton (tanh)", SquashedNewton, {"max_iter": 15, "multi_start": 1}),
            ("bfgs (tanh)", BFGS, {"max_iter": 30, "multi_start": 1}),
            ("lbfgs (tanh)", LBFGS, {"max_iter": 30, "multi_start": 1}),
            ("adam (tanh)", Adam, {"max_iter": 50, "lr": 0.2, "multi_start": 1}),
        ]:
            rows.append(summarize(name, 5, 2, run_solver(cls(obj, V_MAX, **kw), probs, 5, 2), ref))
    # 2. N_P sweep, N_C = 2 and N_C = N_P
    sweep = Problems(states, model, sweep_idx)
    for n_p in horizons:
        for n_c in [2] if args.growth_only else sorted({2, n_p}):
            if n_p == 5 and n_c == 2 and sweep_idx == main_idx:
                continue
            o = objective(n_p, n_c)
            r_ref = None
            if not args.growth_only:
                r_ref = run_solver(SLSQP(o, V_MAX), sweep, n_p, n_c)
                rows.append(summarize("slsqp", n_p, n_c, r_ref, None))
            rows.append(
                summarize(
                    "pnewton (default)",
                    n_p,
                    n_c,
                    run_solver(ProjectedNewton(o, V_MAX), sweep, n_p, n_c),
                    r_ref,
                )
            )
            if not args.no_compile and n_p in args.compile_horizons and n_c == 2:
                t0 = time.perf_counter()
                cs = CompiledProjectedNewton(o, V_MAX)
                cs.solve(sweep.problem(sweep_idx[0], n_p), sweep.warm(sweep_idx[0], n_c))
                compile_s = time.perf_counter() - t0
                rows.append(summarize(COMPILED, n_p, n_c, run_solver(cs, sweep, n_p, n_c), r_ref))
                rows[-1]["compile_s"] = compile_s
    # 3. one batched call, B problems (the recorded states, repeated)
    batch_rows = [main_idx[i % len(main_idx)] for i in range(args.batch)]
    problem, warm = probs.batch(batch_rows, 5, 2)
    solver = ProjectedNewton(obj, V_MAX)
    solver.solve(problem, warm)
    t0 = time.perf_counter()
    res = solver.solve(problem, warm)
    t_batch = time.perf_counter() - t0
    ref_cost = {i: c for i, c in zip(main_idx, ref["cost"], strict=True)}
    ratio = res.cost.numpy() / np.asarray([ref_cost[i] for i in batch_rows])
    batch_row = {
        "solver": f"pnewton batched B={args.batch}",
        "N_P": 5,
        "N_C": 2,
        "n": args.batch,
        "batch_call_ms": 1e3 * t_batch,
        "per_problem_ms": 1e3 * t_batch / args.batch,
        "median_cost": float(res.cost.median()),
        "share_within_1pct": float(np.mean(ratio <= 1.01)),
        "slsqp_sequential_ms": 1e3 * statistics.median(ref["time"]) * args.batch,
    }
    # 4. profile of one iteration
    prof = profile_iteration(
        obj,
        solver,
        probs.problem(main_idx[len(main_idx) // 2], 5),
        probs.warm(main_idx[len(main_idx) // 2], 2),
    )
    if compiled is not None:
        prof.update(profile_compiled(compiled, probs.problem(main_idx[len(main_idx) // 2], 5),
                                     probs.warm(main_idx[len(main_idx) // 2], 2)))

    # growth in N_P (N_C = 2): time(N_P) / time(5) against N_P / 5
    def growth_of(name: str) -> dict[str, float]:
        med = {r["N_P"]: r["median_ms"] for r in rows if r["solver"] == name and r["N_C"] == 2}
        return {str(k): med[k] / med[5] for k in sorted(med)} if 5 in med else {}

    growth = growth_of("pnewton (default)")
    growth_compiled = growth_of(COMPILED)

    cols = [
        "solver",
        "N_P",
        "N_C",
        "n",
        "median_ms",
        "p95_ms",
        "median_cost",
        "mean_evals",
        "speedup_vs_slsqp",
        "cost_ratio_vs_slsqp",
        "share_within_1pct",
        "compile_s",
    ]
    print_table(rows, cols)
    print()
    print_table(
        [batch_row],
        [
            "solver",
            "n",
            "batch_call_ms",
            "per_problem_ms",
            "slsqp_sequential_ms",
            "median_cost",
            "share_within_1pct",
        ],
    )
    print("\nprofile of one iteration of the default solver (B = 1, N_P = 5, N_C = 2), ms:")
    print_table([{k: v for k, v in prof.items()}], list(prof))
    for label, gr in (("eager", growth), ("compiled", growth_compiled)):
        if gr:
            print(
                f"\ntime(N_P) / time(5), N_C = 2, {label}:",
                {k: round(v, 2) for k, v in gr.items()},
                "(linear would be N_P / 5)",
            )
    d = rows[2] if compiled is not None else rows[1]
    bars = {
        "solver": d["solver"],
        "median_ms_le_10": d["median_ms"] <= 10.0,
        "speedup_ge_2": d["speedup_vs_slsqp"] >= 2.0,
        "cost_le_slsqp": d["cost_ratio_vs_slsqp"] <= 1.0 + 1e-6,
        "growth_at_most_linear": all(
            v <= int(k) / 5 * 1.1 for gr in (growth, growth_compiled) for k, v in gr.items()
        ),
    }
    print("bars:", bars)
    path = write_json(
        "solver",
        {
            "model": model_name,
            "rows": rows,
            "batched": batch_row,
            "profile": prof,
            "growth_vs_np": growth,
            "growth_vs_np_compiled": growth_compiled,
            "bars": bars,
            "command": "python benchmarks/solver.py "
            + " ".join(
                f"--{k.replace('_', '-')} {v}"
                for k, v in vars(args).items()
                if v not in (None, False)
            ),
        },
    )
    print(f"\nJSON: {path}")


if __name__ == "__main__":
    main()
