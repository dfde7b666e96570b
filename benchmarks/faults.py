"""Fault campaign (issue 6): S2 under each fault and under joint noise, several seeds.

    .venv/bin/python benchmarks/faults.py                      # 2 seeds, S2 cut to 40 s (~6 min)
    .venv/bin/python benchmarks/faults.py --seeds 0 1 2 --duration 110

Table: crashes, non-finite voltages, collisions, tracking RMSE after the hold, and recovery time
(from the fault until the tracking error is back under 2 cm for good; the fault-free run peaks
at about 1.4 cm at the rectangle's corners). Bars: 0 crashes, 0 non-finite
voltages, 0 collisions for σ ≤ 1e-3 rad and for the single-motor gain loss.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import traceback
from pathlib import Path

import numpy as np
from _common import print_table, setup, write_json
from hydra import compose, initialize_config_dir

from nnmpc.runner import CONF_DIR, run

FAULT_TIME = 20.0
FAULTS = {
    "none": [],
    "noise 1e-3": ["+scenario.faults.joint_noise_std=0.001"],
    "noise 1e-2": ["+scenario.faults.joint_noise_std=0.01"],
    "joint dropout 2 s": [f"+scenario.faults.joint_dropout=[[{FAULT_TIME},{FAULT_TIME + 2}]]"],
    "obstacle dropout 3 s": [f"+scenario.faults.obstacle_dropout=[[{FAULT_TIME},{FAULT_TIME + 3}]]"],
    "sphere appears": [f"+scenario.spheres.sphere.appear_at={FAULT_TIME}"],
    "motor 2 gain x0.5": [f"+scenario.faults.motor_gain_loss={{time:{FAULT_TIME},joint:2,factor:0.5}}"],
    "solver NaN x3": [f"+scenario.faults.solver_fault_at=[{FAULT_TIME},{FAULT_TIME + 0.5},{FAULT_TIME + 1}]"],
    "joint spike 1e3 rad": [f"+scenario.faults.joint_spike={{time:{FAULT_TIME},joint:3,value:1000.0}}"],
}


def recovery_time(t: np.ndarray, err: np.ndarray, start: float, threshold: float = 0.02) -> float:
    """Seconds from ``start`` until the error is below ``threshold`` for good (0 if it never left)."""
    after = t >= start
    bad = np.where(after & (err >= threshold))[0]
    if bad.size == 0:
        return 0.0
    last = bad[-1]
    return math.inf if last == len(t) - 1 else float(t[last + 1] - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--duration", type=float, default=40.0, help="S2 run length, s (the paper's is 110)")
    ap.add_argument("--only", nargs="+", choices=list(FAULTS))
    args = ap.parse_args()
    setup(1)
    rows, raw = [], {}
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for name in args.only or list(FAULTS):
            crashes = nonfinite = collisions = 0
            rmses, recov, clear = [], [], []
            for seed in args.seeds:
                run_dir = Path(tmp) / f"{len(raw)}"
                cfg = compose("config", overrides=["experiment=paper_fig15", f"scenario.duration={args.duration}",
                                                   f"seed={seed}", "progress=false", "logger.enabled=false",
                                                   f"run_dir={run_dir}", *FAULTS[name]])
                try:
                    m = run(cfg)
                except Exception:
                    crashes += 1
                    raw[f"{name} seed {seed}"] = {"crash": traceback.format_exc()}
                    continue
                ts = np.load(run_dir / "timeseries.npz")
                v = ts["u"]
                nonfinite += int((~np.isfinite(v)).sum() + (np.abs(v) > 24.0).sum())
                collisions += m["collisions"]
                rmses.append(m["tracking_rmse_m"])
                clear.append(m["min_clearance_m"])
                recov.append(recovery_time(ts["t"], ts["tracking_error"], FAULT_TIME) if name != "none" else 0.0)
                raw[f"{name} seed {seed}"] = m
            rows.append({"fault": name, "runs": len(args.seeds), "crashes": crashes, "nonfinite_V": nonfinite,
                         "collisions": collisions, "rmse_cm_mean": 100 * float(np.mean(rmses)) if rmses else math.nan,
                         "min_clearance_cm": 100 * float(np.min(clear)) if clear else math.nan,
                         "recovery_s_max": float(np.max(recov)) if recov else math.nan})
            print(rows[-1], flush=True)
    print()
    print_table(rows, ["fault", "runs", "crashes", "nonfinite_V", "collisions", "rmse_cm_mean", "min_clearance_cm",
                       "recovery_s_max"])
    path = write_json("faults", {"rows": rows, "runs": raw, "duration_s": args.duration, "seeds": args.seeds,
                                 "fault_time_s": FAULT_TIME})
    print(f"\nJSON: {path}")


if __name__ == "__main__":
    main()
