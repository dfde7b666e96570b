"""Scene families of the arms (issue 20 item 4): each draw's placement checks, and the paired
comparison of two campaigns over the same draws.

    .venv/bin/python benchmarks/scene_families.py draws --experiment panda_family --robots 16 --seed 1000
    .venv/bin/python benchmarks/scene_families.py pairs RUN_DIR_ON RUN_DIR_OFF [--also SHARD_ON SHARD_OFF ...]

``draws`` prints, per robot, what its draw was checked for (:class:`nnmpc.scenarios.scene_family.FamilyChecks`):
the box's and the sphere's depth into the obstacle-free motion's capsules (negative: the free
motion runs into it), their clearance from the tool path, the box's clearance from the arm at θ0
and the sphere's when it appears, and how many rectangles were drawn until one passed.

``pairs`` reads two campaigns' ``metrics.json`` (robot b in each has the same draw: same seed),
each given as one or more run directories (shards, merged by robot number), and prints for each
the median and 95th percentile of the tracking RMSE after the hold, the worst error after the
hold, robots that collided, joint-stop hits, samples beyond a joint limit and diverged robots
(not controlled, or off the path by more than ``--diverged-cm`` after the hold); then the paired
RMSE differences (first − second) with the Wilcoxon signed-rank p-value (scipy).
Writes ``benchmarks/results/scene_families_<command>.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _common import print_table, setup, write_json


def _draws(experiment: str, robots: int, seed: int) -> list[dict[str, object]]:
    from hydra import compose, initialize_config_dir

    from nnmpc.runner import CONF_DIR
    from nnmpc.sim.campaign import draw_scenarios

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment={experiment}", f"seed={seed}", f"campaign.robots={robots}"])
    rows = []
    for d in draw_scenarios(cfg):
        c = d.scenario.family_checks.as_dict()
        rows.append({"robot": d.robot, "tries": int(c["tries"]),
                     "box_free_cm": 100 * c["box_free_depth_m"], "box_tool_cm": 100 * c["box_tool_clearance_m"],
                     "box_start_cm": 100 * c["box_start_clearance_m"], "box_t_s": c["box_time_s"],
                     "sphere_free_cm": 100 * c["sphere_free_depth_m"],
                     "sphere_tool_cm": 100 * c["sphere_tool_clearance_m"],
                     "sphere_appear_cm": 100 * c["sphere_appear_clearance_m"],
                     "sphere_appear_s": c["sphere_appear_s"], "sphere_cross_s": c["sphere_cross_s"],
                     "speed_cm_s": 100 * d.scenario.speed})
    return rows


def _robots(dirs: list[str]) -> dict[int, dict]:
    out: dict[int, dict] = {}
    for d in dirs:
        m = json.loads((Path(d) / "metrics.json").read_text())
        for r in m["robots"]:
            out[int(r["robot"])] = r
    return out


def _summary(robots: dict[int, dict], diverged_cm: float) -> dict[str, object]:
    rmse = np.array([r["tracking_rmse_m"] for r in robots.values()]) * 100
    worst = np.array([r["tracking_max_m"] for r in robots.values()]) * 100
    diverged = sum(1 for r, w in zip(robots.values(), worst, strict=True)
                   if (r.get("health") or {}).get("controlled") is False or not w <= diverged_cm)
    return {"robots": len(robots), "rmse_median_cm": float(np.median(rmse)),
            "rmse_p95_cm": float(np.percentile(rmse, 95)), "worst_after_hold_cm": float(np.max(worst)),
            "collided": sum(1 for r in robots.values() if r["collisions"] > 0),
            "collisions": int(sum(r["collisions"] for r in robots.values())),
            "joint_stop_hits": int(sum(r["joint_limit_hits"] for r in robots.values())),
            "samples_beyond_limit": int(sum(r["joint_limit_violations"] for r in robots.values())),
            "diverged": diverged}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    dr = sub.add_parser("draws")
    dr.add_argument("--experiment", default="panda_family")
    dr.add_argument("--robots", type=int, default=16)
    dr.add_argument("--seed", type=int, default=1000)
    pr = sub.add_parser("pairs")
    pr.add_argument("first", help="run directory of the first campaign (e.g. adaptation on)")
    pr.add_argument("second", help="run directory of the second campaign (e.g. adaptation=none)")
    pr.add_argument("--also", nargs=2, action="append", default=[], metavar=("FIRST", "SECOND"),
                    help="further shards of the two campaigns")
    pr.add_argument("--diverged-cm", type=float, default=20.0)
    args = ap.parse_args()
    setup()
    if args.command == "draws":
        rows = _draws(args.experiment, args.robots, args.seed)
        print_table(rows, list(rows[0]))
        write_json("scene_families_draws", {"experiment": args.experiment, "seed": args.seed, "draws": rows})
        return
    from scipy.stats import wilcoxon

    a = _robots([args.first, *[x for x, _ in args.also]])
    b = _robots([args.second, *[y for _, y in args.also]])
    if sorted(a) != sorted(b):
        raise SystemExit(f"the campaigns hold different robots: {sorted(a)} against {sorted(b)}")
    rows = [{"run": name, **_summary(r, args.diverged_cm)} for name, r in (("first", a), ("second", b))]
    print_table(rows, list(rows[0]))
    keys = sorted(a)
    diff = np.array([a[k]["tracking_rmse_m"] - b[k]["tracking_rmse_m"] for k in keys]) * 100
    p = float(wilcoxon(diff).pvalue) if np.any(diff != 0) else 1.0
    pair = {"mean_diff_cm": float(diff.mean()), "median_diff_cm": float(np.median(diff)),
            "first_lower_on": int((diff < 0).sum()), "pairs": len(keys), "wilcoxon_p": p}
    print_table([pair], list(pair))
    write_json("scene_families_pairs", {"first": [args.first, *[x for x, _ in args.also]],
                                        "second": [args.second, *[y for _, y in args.also]],
                                        "summary": rows, "paired": pair})


if __name__ == "__main__":
    main()
