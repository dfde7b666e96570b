"""The paper's four experiments in full, and the ablations (issue 5); the Panda's and the UR5's
scenarios with the learned model and with the oracle (issue 12).

    .venv/bin/python benchmarks/experiments.py                  # the paper's runs (~5 min), README table + JSON
    .venv/bin/python benchmarks/experiments.py --only S1         # one row
    .venv/bin/python benchmarks/experiments.py --group arms      # the arms' rows, README block `arms`
    .venv/bin/python benchmarks/experiments.py --only "panda path" "panda path oracle"
    .venv/bin/python benchmarks/experiments.py --group arms --jobs 2 --reuse   # stored rows read back

Each row runs in a process of its own and is stored in ``benchmarks/results/experiment_rows/``;
``--jobs 2`` runs two at once (their time columns then share the cores), ``--reuse`` reads stored rows
with the same overrides back instead of re-running them (the slow oracle rows).

Bars (learned model, Lyapunov adaptation): S1 and S2 tracking RMSE after the hold ≤ 1 cm and zero
collisions; S3 target caught within 30 s, zero collisions; S4 RMSE over the 40 s after the change
≤ 1.5 cm and lower than with adaptation=none; S1 wall time ≤ 20 s. Arms (issue 12): on the path with
the static box and with the moving sphere, RMSE ≤ 1 cm and ≤ 2× the oracle's row, zero collisions;
the moving target caught within half the scenario's duration (15 s); Panda's median solve time
≤ 3× S1's in the same run. The ``... free`` rows are the placement checks: the oracle with the
obstacle terms off must collide (the sphere's check without the box), or the obstacle tests
nothing. The oracle rows are slow (seconds per solve: the true dynamics, differentiated).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import print_table, setup, write_json
from hydra import compose, initialize_config_dir

from nnmpc.runner import CONF_DIR, run

RUNS = {
    "S1": ["experiment=paper_fig6"],
    "S2": ["experiment=paper_fig15"],
    "S3": ["experiment=paper_fig22"],
    "S4": ["experiment=paper_fig28"],
    "S1 oracle": ["experiment=paper_fig6", "model=oracle"],
    "S1 clearance off": ["experiment=paper_fig6", "cost.terms.clearance=null"],
    "S2 const_velocity": ["experiment=paper_fig15", "object_predictor=const_velocity"],
    "S4 adaptation=none": ["experiment=paper_fig28", "adaptation=none"],
    "S4 disturbance=none": ["experiment=paper_fig28", "disturbance=none"],
    "S1 compiled": ["experiment=paper_fig6", "solver=pgn_compiled"],
    "S2 casadi": ["experiment=paper_fig15", "solver=casadi"],
}
FREE = ["model=oracle", "cost.terms.obstacle=null", "cost.terms.clearance=null"]
#: s: the placement checks run until just past where the obstacle-free motion meets the obstacle (the
#: scenario files say where: the box near the path's lower right corner or along its lower edge, the
#: sphere at t = 5-10 s), not the whole path: the oracle takes seconds per solve
FREE_UNTIL = {("panda", "path"): 16.0, ("ur5", "path"): 21.0, ("panda", "dynamic"): 12.0, ("ur5", "dynamic"): 12.0}
ARM_RUNS = {
    **{f"{robot} {name}{suffix}": [f"experiment={robot}_{name}", *extra]
       for robot in ("panda", "ur5") for name in ("path", "dynamic", "target")
       for suffix, extra in (("", []), (" lyapunov", ["adaptation=lyapunov"]), (" oracle", ["model=oracle"]))
       if not (name == "target" and suffix)},
    **{f"{robot} path free": [f"experiment={robot}_path", *FREE, f"scenario.duration={FREE_UNTIL[robot, 'path']}"]
       for robot in ("panda", "ur5")},
    **{f"{robot} dynamic free": [f"experiment={robot}_dynamic", "~scenario.boxes.box", *FREE,
                                 f"scenario.duration={FREE_UNTIL[robot, 'dynamic']}"] for robot in ("panda", "ur5")},
}
GROUPS = {"paper": RUNS, "arms": {"S1": RUNS["S1"], **ARM_RUNS}}  # S1: the paper arm's solve time beside
ALL_RUNS = {**RUNS, **ARM_RUNS}
README = Path(__file__).resolve().parents[1] / "README.md"
MARKERS = {"paper": ("<!-- experiments:start -->", "<!-- experiments:end -->"),
           "arms": ("<!-- arms:start -->", "<!-- arms:end -->")}


def _cm(x: float | None) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.2f}"


def row(name: str, m: dict) -> dict[str, object]:
    share = m["time_share"]
    return {
        "run": name,
        "overrides": " ".join(ALL_RUNS[name]),
        "rmse_cm": _cm(m["tracking_rmse_m"]),
        "max_cm": _cm(m["tracking_max_m"]),
        "rmse_after_change_cm": _cm(m.get("tracking_rmse_after_change_m")),
        "min_clearance_cm": _cm(m["min_clearance_m"]),
        "collisions": m["collisions"],
        "capture_s": "–" if "capture_time_s" not in m or math.isnan(m["capture_time_s"])
        else f"{m['capture_time_s']:.1f}",
        "solve_ms_median": f"{m['solve_time_ms']['median']:.1f}",
        "wall_s": f"{m['wall_time_s']:.1f}",
        "share solve/plant/pred/log": "/".join(
            f"{100 * v:.0f}" for v in (share["solve"], share["plant"], share["adapt"] + share["forecast"],
                                       share["log"] + share["monitor"])),
    }


COLUMNS = ["run", "rmse_cm", "max_cm", "rmse_after_change_cm", "min_clearance_cm", "collisions", "capture_s",
           "solve_ms_median", "wall_s", "share solve/plant/pred/log"]


def write_readme(rows: list[dict[str, object]], group: str = "paper") -> None:
    head = "| " + " | ".join(COLUMNS[:1] + ["overrides"] + COLUMNS[1:]) + " |"
    sep = "|" + "---|" * (len(COLUMNS) + 1)
    lines = [head, sep]
    for r in rows:
        lines.append("| " + " | ".join(str(r[c]) for c in COLUMNS[:1]) + f" | `{r['overrides']}` | "
                     + " | ".join(str(r[c]) for c in COLUMNS[1:]) + " |")
    text = README.read_text()
    start, end = MARKERS[group]
    block = f"{start}\n" + "\n".join(lines) + f"\n{end}"
    if start in text:
        text = re.sub(re.escape(start) + ".*?" + re.escape(end), block, text, flags=re.S)
    else:
        text += "\n" + block + "\n"
    README.write_text(text)


ROWS_DIR = Path(__file__).resolve().parent / "results" / "experiment_rows"


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def run_row(name: str, out: Path) -> None:
    """One row in this process: the run's metrics into ``out`` (JSON)."""
    setup(1)
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*ALL_RUNS[name], f"run_dir={tmp}/run", "progress=false",
                                           "logger.enabled=true"])
        m = run(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"name": name, "overrides": ALL_RUNS[name], "metrics": m}, indent=1, default=str))


def run_rows(names: list[str], jobs: int, reuse: bool) -> dict[str, dict]:
    """Each row in a process of its own (``jobs`` at a time); with ``reuse``, rows already stored in
    ``benchmarks/results/experiment_rows/`` with the same overrides are read back instead."""
    results: dict[str, dict] = {}
    todo: list[str] = []
    for name in names:
        stored = ROWS_DIR / f"{_slug(name)}.json"
        if reuse and stored.is_file() and json.loads(stored.read_text())["overrides"] == ALL_RUNS[name]:
            results[name] = json.loads(stored.read_text())["metrics"]
            print(f"{name}: stored row reused ({stored.name})", flush=True)
        else:
            todo.append(name)
    running: list[tuple[str, subprocess.Popen]] = []
    while todo or running:
        while todo and len(running) < jobs:
            name = todo.pop(0)
            cmd = [sys.executable, __file__, "--row", name]
            running.append((name, subprocess.Popen(cmd, stdout=subprocess.DEVNULL)))
        time.sleep(0.5)
        for name, proc in list(running):
            if proc.poll() is None:
                continue
            running.remove((name, proc))
            if proc.returncode != 0:
                raise SystemExit(f"row {name!r} failed (exit {proc.returncode}): "
                                 f"{sys.executable} {__file__} --row {name!r}")
            results[name] = json.loads((ROWS_DIR / f"{_slug(name)}.json").read_text())["metrics"]
            r = row(name, results[name])
            print(f"{name}: RMSE {r['rmse_cm']} cm, clearance {r['min_clearance_cm']} cm, "
                  f"wall {r['wall_s']} s", flush=True)
    return {name: results[name] for name in names}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=list(ALL_RUNS), help="run these rows only")
    ap.add_argument("--group", choices=list(GROUPS), default="paper", help="the rows run without --only")
    ap.add_argument("--jobs", type=int, default=1,
                    help="rows run at once, one process each (1 for the timing columns: they share the cores)")
    ap.add_argument("--reuse", action="store_true",
                    help="read rows stored by an earlier run (same overrides) instead of re-running them")
    ap.add_argument("--row", choices=list(ALL_RUNS), help=argparse.SUPPRESS)
    ap.add_argument("--no-readme", action="store_true")
    ap.add_argument("--json", default="experiments", help="name of the JSON file in benchmarks/results/")
    args = ap.parse_args()
    if args.row:
        run_row(args.row, ROWS_DIR / f"{_slug(args.row)}.json")
        return
    if args.jobs < 1:
        ap.error(f"--jobs {args.jobs}: allowed 1 or more")
    names = args.only or list(GROUPS[args.group])
    results = run_rows(names, args.jobs, args.reuse)
    rows = [row(name, m) for name, m in results.items()]
    print()
    print_table(rows, COLUMNS)
    path = write_json(args.json if args.only or args.group == "paper" else f"{args.json}_{args.group}",
                      {"runs": results, "rows": rows})
    print(f"\nJSON: {path}")
    if not args.no_readme and args.only is None:
        write_readme(rows, args.group)
        print(f"README table updated: {README}")


if __name__ == "__main__":
    main()
