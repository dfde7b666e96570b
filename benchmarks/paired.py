"""Paired comparison of campaigns: the same robots (same seed, same draws), two settings.

    .venv/bin/python benchmarks/paired.py RUN_A RUN_B [RUN_C ...] [--metric tracking_rmse_m]
        [--json benchmarks/results/paired.json]

Each RUN is a campaign's run directory (its ``metrics.json``), or several joined by ``+`` (the
shards of one campaign, ``campaign.shard``); RUN_A is the baseline. For every
other run the robots present in both are paired by index and the script prints, per run: the
median, p95 and worst of the metric (cm for the ``_m`` metrics), the robots where it is lower than
the baseline's, the median paired difference, the two-sided Wilcoxon signed-rank p-value of the
differences, and the counts that must stay zero (collisions, joint-stop hits, fallbacks, robots
whose RMSE exceeds ``--diverged`` cm). A run that did not complete is refused: its metrics are a
snapshot of part of the run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

COUNTS = ("collisions", "joint_limit_hits", "joint_limit_violations", "solver_fallbacks")


def load_robots(run: Path) -> dict[int, dict[str, Any]]:
    """The per-robot metrics of a completed campaign run directory (or of ``+``-joined shards),
    by robot index."""
    parts = str(run).split("+")
    if len(parts) > 1:
        merged: dict[int, dict[str, Any]] = {}
        for part in parts:
            merged.update(load_robots(Path(part)))
        return merged
    path = run / "metrics.json" if run.is_dir() else run
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"paired.py: cannot read {path}: {err}") from None
    if not metrics.get("complete", False):
        raise SystemExit(f"paired.py: {path} is not a completed run (a snapshot of part of it)")
    robots = metrics.get("robots") or [metrics]
    return {int(r.get("robot", 0)): r for r in robots}


def wilcoxon_p(diff: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of the paired differences (zeros dropped)."""
    from scipy.stats import wilcoxon

    d = diff[np.isfinite(diff) & (diff != 0)]
    if d.size < 1:
        return float("nan")
    return float(wilcoxon(d).pvalue)


def compare(base: dict[int, dict[str, Any]], other: dict[int, dict[str, Any]], metric: str,
            diverged_cm: float) -> dict[str, Any]:
    """The paired statistics of ``other`` against ``base`` (see the module docstring)."""
    ids = sorted(set(base) & set(other))
    if not ids:
        raise SystemExit("paired.py: the runs share no robot")
    scale = 100.0 if metric.endswith("_m") else 1.0
    a = np.array([float(base[i][metric]) for i in ids]) * scale
    b = np.array([float(other[i][metric]) for i in ids]) * scale
    rmse = np.array([float(other[i].get("tracking_rmse_m", np.nan)) for i in ids]) * 100.0
    row: dict[str, Any] = {
        "robots": len(ids),
        "median": float(np.median(b)),
        "p95": float(np.percentile(b, 95)),
        "worst": float(np.max(b)),
        "lower_than_base": int((b < a).sum()),
        "median_difference": float(np.median(b - a)),
        "wilcoxon_p": wilcoxon_p(b - a),
        "diverged": int((rmse > diverged_cm).sum()),
    }
    for key in COUNTS:
        row[key] = int(sum(int(other[i].get(key, 0)) for i in ids))
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories; the first is the baseline")
    ap.add_argument("--metric", default="tracking_rmse_m")
    ap.add_argument("--diverged", type=float, default=5.0, help="cm: a robot above this RMSE counts as diverged")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    base = load_robots(args.runs[0])
    rows = {str(args.runs[0]): compare(base, base, args.metric, args.diverged)}
    for run in args.runs[1:]:
        rows[str(run)] = compare(base, load_robots(run), args.metric, args.diverged)
    head = ("run", "n", "median", "p95", "worst", "lower", "med diff", "Wilcoxon p", "diverged", *COUNTS)
    print(" | ".join(head))
    for name, r in rows.items():
        print(" | ".join([Path(name.split("+")[0]).name, str(r["robots"]), f"{r['median']:.3g}", f"{r['p95']:.3g}",
                          f"{r['worst']:.3g}", str(r["lower_than_base"]), f"{r['median_difference']:+.3g}",
                          f"{r['wilcoxon_p']:.2g}", str(r["diverged"]), *(str(r[k]) for k in COUNTS)]))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"metric": args.metric, "baseline": str(args.runs[0]), "rows": rows},
                                        indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
