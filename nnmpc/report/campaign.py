"""Campaign figures: distributions over the B robots of one campaign directory.

The directory's format is documented in :mod:`nnmpc.report.data` (``metrics.json`` with a
``robots`` list of per-robot metrics, ``timeseries.npz`` with a leading robot dimension).

- ``campaign_metrics``: histograms over robots of the tracking RMSE (cm), the minimum clearance
  (cm) and, when the scenario has a target, the capture time (s; robots that never caught it are
  counted apart), each with the mean, median, 95th percentile and worst marked;
- ``campaign_tracking``: D_P(t) and the true clearance over time: median and 5-95 % band over
  the robots, the worst robot as a thin line.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from nnmpc.report.data import ReportInputError, RunData
from nnmpc.report.figures import DPI, Context, FigureResult, Skip, _finish, _log_y

#: per-robot metric → (axis label, scale to display units, lower is better)
METRICS = {"tracking_rmse_m": ("tracking RMSE (cm)", 100.0, True),
           "min_clearance_m": ("minimum clearance (cm)", 100.0, False),
           "tracking_rmse_after_change_m": ("tracking RMSE after the change (cm)", 100.0, True),
           "capture_time_s": ("capture time (s)", 1.0, True)}


def robot_metrics(run: RunData) -> list[dict[str, Any]]:
    """The per-robot metrics list of a campaign's ``metrics.json``."""
    robots = run.metrics.get("robots")
    if not isinstance(robots, list) or not all(isinstance(m, dict) for m in robots):
        raise ReportInputError(f"{run.path / 'metrics.json'}: a campaign needs 'robots': a list of per-robot "
                               "metric objects")
    return robots


def _values(robots: list[dict[str, Any]], key: str) -> tuple[np.ndarray, int]:
    """Finite values of ``key`` over the robots, and how many robots have it undefined (null/NaN)."""
    vals, missing = [], 0
    for m in robots:
        v = m.get(key)
        if isinstance(v, (int, float)) and math.isfinite(v):
            vals.append(float(v))
        elif key in m:
            missing += 1
    return np.asarray(vals), missing


def campaign_metrics(runs: list[RunData], ctx: Context) -> FigureResult:
    """Histograms of the per-robot metrics (one campaign: ``runs[0]``)."""
    run = runs[0]
    robots = robot_metrics(run)
    shown = [(k, *_values(robots, k)) for k in METRICS if any(k in m for m in robots)]
    if not shown:
        return Skip(f"metrics.json's robots have none of {list(METRICS)}")
    fig = Figure(figsize=(4.0 * len(shown), 4.0), dpi=DPI)
    axes = fig.subplots(1, len(shown), squeeze=False)[0]
    for ax, (key, vals, missing) in zip(axes, shown, strict=True):
        label, scale, lower_better = METRICS[key]
        v = scale * vals
        if len(v):
            ax.hist(v, bins=min(max(len(v) // 2, 5), 30), color="tab:blue", alpha=0.75)
            worst = v.max() if lower_better else v.min()
            for x, name, ls in ((v.mean(), "mean", "-"), (np.median(v), "median", "--"),
                                (np.percentile(v, 95 if lower_better else 5), "p95" if lower_better else "p5", ":"),
                                (worst, "worst", "-.")):
                ax.axvline(x, color="crimson", ls=ls, lw=1, label=f"{name} {x:.3g}")
            ax.legend(fontsize=7)
        ax.set_xlabel(label)
        ax.set_ylabel("robots")
        ax.set_title(f"{len(v)} of {len(robots)} robots" + (f" ({missing} undefined)" if missing else ""), fontsize=8)
    return _finish(fig, ctx, f"campaign of {len(robots)} robots: per-robot metrics", [run])


def campaign_tracking(runs: list[RunData], ctx: Context) -> FigureResult:
    """D_P and clearance over time across the robots (one campaign: ``runs[0]``)."""
    run = runs[0]
    ts = run.ts
    panels = [(k, lab) for k, lab in (("tracking_error", "D_P (cm)"), ("clearance", "true clearance (cm)"))
              if k in ts and ts[k].ndim == 2 and bool(np.isfinite(ts[k]).any())]
    if not panels:
        return Skip("timeseries.npz has no per-robot (B, N) tracking_error or clearance with finite values")
    fig = Figure(figsize=(8.0, 0.9 + 2.4 * len(panels)), dpi=DPI)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    t = run.t
    for ax, (key, label) in zip(axes, panels, strict=True):
        x = 100 * np.where(np.isfinite(ts[key]), ts[key], np.nan)
        lo, med, hi = np.nanpercentile(x, [5, 50, 95], axis=0)
        ax.fill_between(t, lo, hi, color="tab:blue", alpha=0.25, lw=0, label="5-95 % of robots")
        ax.plot(t, med, color="tab:blue", lw=1.3, label="median")
        score = np.nanmax(x, axis=1) if key == "tracking_error" else -np.nanmin(x, axis=1)
        b = int(np.nanargmax(score))
        numbers = run.robot_numbers
        number = numbers[b] if len(numbers) == x.shape[0] else b
        ax.plot(t, x[b], color="crimson", lw=0.7, label=f"worst robot ({number})")
        if key == "tracking_error":
            _log_y(ax)
        else:
            ax.axhline(0.0, color="crimson", lw=0.6)
        ax.set_ylabel(label)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    return _finish(fig, ctx, f"campaign of {ts[panels[0][0]].shape[0]} robots over time", [run])


CAMPAIGN_FIGURES = {"campaign_metrics": campaign_metrics, "campaign_tracking": campaign_tracking}
