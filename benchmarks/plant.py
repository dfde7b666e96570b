"""Plant speed, all backends, three robots (issue 11: one period at B = 1 eager ≤ 1 ms; issue 22:
the MuJoCo plant's period for the Panda at B = 1 ≤ 1 ms).

    .venv/bin/python benchmarks/plant.py                 # paper4dof, panda, ur5; table + JSON
    .venv/bin/python benchmarks/plant.py --compile       # adds the torch.compile-d torch plant
    .venv/bin/python benchmarks/plant.py --robots panda --repeats 50
    .venv/bin/python benchmarks/plant.py --mujoco-batches 1 256 --mujoco-threads 2   # rollout threads

One period = 10 RK4 substeps under a held random input (each robot at its own sample time).
Times are CPU time of this thread (``time.thread_time``), medians over many repeats, one torch
thread: the machine is shared, so wall time would measure the neighbours. ``pinocchio`` loops over
instances (its per-instance cost is flat in B); ``torch`` integrates the batch at once. The
``auto_max_batch`` line gives the largest measured B at which pinocchio's period is not slower
than torch's: the basis of ``nnmpc.robot.plant.AUTO_PINOCCHIO_MAX_BATCH``. The second table is the
kinematics + link–obstacle distance call of one solver evaluation (capsules per robot).

``mujoco`` (needs the ``mujoco`` extra) is MuJoCo's own integrator and 2 ms step (50 steps per
0.1 s period, 250 per 0.5 s), contacts and joint limits on, stepped by ``mujoco.rollout``; with
``--mujoco-threads`` > 1 its worker threads run outside this thread, so those rows are wall time
(``timer`` column). ``vs_pinocchio`` is a row's period over pinocchio's at the same B in the same run:
quote that ratio, not the absolute times, on a shared machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from _common import print_table, setup, write_json

from nnmpc.geometry import link_obstacle_distances, min_clearance
from nnmpc.robot import Plant, build_robot
from nnmpc.robot.backends.mujoco_backend import mujoco_available
from nnmpc.robot.plant import AUTO_PINOCCHIO_MAX_BATCH


def thread_median(fn: Callable[[], object], repeats: int, warmup: int = 2,
                  clock: Callable[[], float] = time.thread_time) -> float:
    """Median time of one call of ``fn`` by ``clock`` (default: CPU time of this thread), s."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        samples.append(clock() - t0)
    return statistics.median(samples)


def repeats_for(seconds_per_call: float, budget: float, lo: int = 5, hi: int = 1000) -> int:
    return int(min(hi, max(lo, budget / max(seconds_per_call, 1e-6))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", nargs="+", default=["paper4dof", "panda", "ur5"])
    ap.add_argument("--torch-batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--pinocchio-batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    ap.add_argument("--mujoco-batches", type=int, nargs="+", default=[1, 256],
                    help="B of the MuJoCo plant (none: --mujoco-batches with no value; skipped without mujoco)")
    ap.add_argument("--mujoco-threads", type=int, default=1, help="rollout threads of the MuJoCo plant")
    ap.add_argument("--compile", action="store_true", help="also time the torch.compile-d torch plant")
    ap.add_argument("--budget", type=float, default=2.0, help="seconds of CPU time per row (sets the repeats)")
    ap.add_argument("--repeats", type=int, default=None, help="fixed repeats per row instead of --budget")
    args = ap.parse_args()
    setup(1)
    rows, crossover = plant_rows(args)
    print_table(rows, ["robot", "n", "T_s", "backend", "compiled", "B", "period_ms", "per_robot_ms",
                       "robot_periods_per_s", "vs_pinocchio", "first_call_s", "repeats", "timer"])
    print(f"\nauto_max_batch (largest measured B where pinocchio <= torch): {crossover}; "
          f"AUTO_PINOCCHIO_MAX_BATCH = {AUTO_PINOCCHIO_MAX_BATCH}")
    geo_rows = distance_rows(args)
    print()
    print_table(geo_rows, ["robot", "capsules", "B", "median_ms"])
    b1 = {name: next(r["period_ms"] for r in rows if r["robot"] == name and r["backend"] == "pinocchio"
                     and r["B"] == 1) for name in args.robots if 1 in args.pinocchio_batches}
    path = write_json("plant", {"rows": rows, "kinematics_distance": geo_rows, "auto_max_batch": crossover,
                                "AUTO_PINOCCHIO_MAX_BATCH": AUTO_PINOCCHIO_MAX_BATCH,
                                "bars": {"B1_period_ms": 1.0, "mujoco_panda_B1_period_ms": 1.0},
                                "B1_pinocchio_period_ms": b1,
                                "timer": "time.thread_time, median"})
    print(f"\nJSON: {path}")


def plant_rows(args: argparse.Namespace) -> tuple[list[dict[str, object]], dict[str, int | None]]:
    """One row per robot, backend and B: the period of one plant step; and per robot the
    largest measured B at which pinocchio is not slower than torch."""
    rows: list[dict[str, object]] = []
    crossover: dict[str, int | None] = {}
    for name in args.robots:
        robot = build_robot(name)
        n = robot.n_joints
        T = float(robot.run_defaults["sample_time"])
        modes = [("pinocchio", False, args.pinocchio_batches), ("torch", False, args.torch_batches)]
        if args.compile:
            modes.append(("torch", True, args.torch_batches))
        if mujoco_available() and args.mujoco_batches:
            modes.append(("mujoco", False, args.mujoco_batches))
        period: dict[tuple[str, bool, int], float] = {}
        for backend, compiled, batches in modes:
            for B in batches:
                wall = backend == "mujoco" and args.mujoco_threads > 1
                clock = time.perf_counter if wall else time.thread_time
                options = {"threads": args.mujoco_threads} if backend == "mujoco" else None
                plant = Plant(robot, sample_time=T, batch_size=B, backend=backend, compile=compiled,
                              backend_options=options)
                gen = torch.Generator().manual_seed(0)
                u = 0.5 * robot.u_max * (2 * torch.rand(B, n, generator=gen, dtype=torch.float64) - 1)
                t0 = clock()
                plant.step(u)
                first = clock() - t0
                reps = args.repeats or repeats_for(first, args.budget)
                t = thread_median(lambda p=plant, v=u: p.step(v), repeats=reps, clock=clock)
                period[(backend, compiled, B)] = t
                rows.append({"robot": name, "n": n, "T_s": T, "backend": backend, "compiled": compiled, "B": B,
                             "period_ms": 1e3 * t, "per_robot_ms": 1e3 * t / B, "robot_periods_per_s": B / t,
                             "first_call_s": first, "repeats": reps, "timer": "wall" if wall else "thread"})
        for r in rows:
            pin = period.get(("pinocchio", False, int(r["B"])))  # type: ignore[call-overload]
            if r["robot"] == name and pin:
                r["vs_pinocchio"] = float(r["period_ms"]) / (1e3 * pin)  # type: ignore[arg-type]
        wins = [B for B in args.pinocchio_batches if ("torch", False, B) in period
                and period[("pinocchio", False, B)] <= period[("torch", False, B)]]
        crossover[name] = max(wins) if wins else None
    return rows, crossover


def distance_rows(args: argparse.Namespace) -> list[dict[str, object]]:
    """The capsule-obstacle distance's time per robot and B."""
    geo_rows: list[dict[str, object]] = []
    for name in args.robots:
        kin = build_robot(name).kinematics
        n = kin.n_joints
        box_c = torch.tensor([[[0.30, -0.20, 0.20]]], dtype=torch.float64)
        box_h = torch.full((1, 3), 0.07, dtype=torch.float64)
        for B in (1, 1024):
            q = torch.randn(B, n, dtype=torch.float64)
            sph = torch.randn(B, 1, 3, dtype=torch.float64) * 0.3
            rad = torch.full((1,), 0.1, dtype=torch.float64)

            def call(q=q, sph=sph, rad=rad, kin=kin, box_c=box_c, box_h=box_h):
                seg = kin.capsule_segments(q)
                return min_clearance(link_obstacle_distances(seg, kin.capsule_radii, sph, rad, box_c, box_h))

            with torch.no_grad():
                t = thread_median(call, repeats=args.repeats or 200)
            geo_rows.append({"robot": name, "capsules": kin.n_capsules, "B": B, "median_ms": 1e3 * t})
    return geo_rows


if __name__ == "__main__":
    main()
