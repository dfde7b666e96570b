"""Plant and geometry speed (issue 2): one sample period and the kinematics + distance call.

    .venv/bin/python benchmarks/plant.py            # eager and compiled plant, float64
    .venv/bin/python benchmarks/plant.py --no-compile

Bars: B = 1 period ≤ 5 ms; B = 1024 ≥ 20,000 robot-periods per second (T = 0.5 s, 10 substeps).
"""

from __future__ import annotations

import argparse
import time

import torch
from _common import median_time, print_table, setup, write_json

from nnmpc.geometry import link_obstacle_distances, min_clearance
from nnmpc.robot import Plant, build_robot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile-d plant")
    ap.add_argument("--dtypes", nargs="+", default=["float64"], choices=["float32", "float64"])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    setup(1)
    robot = build_robot()
    rows = []
    modes = [False] if args.no_compile else [False, True]
    for dtype_name in args.dtypes:
        dtype = getattr(torch, dtype_name)
        for compiled in modes:
            for B in args.batches:
                plant = Plant(robot, batch_size=B, dtype=dtype, compile=compiled)
                gen = torch.Generator().manual_seed(0)
                volts = (torch.rand(B, 4, generator=gen, dtype=dtype) * 2 - 1) * 24
                t0 = time.perf_counter()
                plant.step(volts)
                first = time.perf_counter() - t0
                t = median_time(lambda p=plant, v=volts: p.step(v), repeats=args.repeats)
                rows.append({"what": "plant period", "dtype": dtype_name, "compiled": compiled, "B": B,
                             "median_ms": 1e3 * t, "robot_periods_per_s": B / t, "first_call_s": first})
    robot64 = build_robot()
    kin = robot64.kinematics
    box_c = torch.tensor([[[0.30, -0.20, 0.20]]], dtype=torch.float64)
    box_h = torch.full((1, 3), 0.07, dtype=torch.float64)
    for B in (1, 1024):
        q = torch.randn(B, 4, dtype=torch.float64)
        sph = torch.randn(B, 1, 3, dtype=torch.float64) * 0.3
        rad = torch.full((1,), 0.1, dtype=torch.float64)

        def call(q=q, sph=sph, rad=rad):
            seg = kin.capsule_segments(q)
            return min_clearance(link_obstacle_distances(seg, kin.capsule_radius, sph, rad, box_c, box_h))

        with torch.no_grad():
            t = median_time(call, repeats=50, inner=5)
        rows.append({"what": "kinematics+distance", "dtype": "float64", "compiled": False, "B": B,
                     "median_ms": 1e3 * t, "robot_periods_per_s": "", "first_call_s": ""})
    print_table(rows, ["what", "dtype", "compiled", "B", "median_ms", "robot_periods_per_s", "first_call_s"])
    path = write_json("plant", {"rows": rows, "bars": {"B1_period_ms": 5.0, "B1024_robot_periods_per_s": 20000}})
    print(f"\nJSON: {path}")


if __name__ == "__main__":
    main()
