"""``nnmpc-report RUN_DIR [RUN_DIR …]``: paper-style figures from finished runs.

One run directory: its figures go to ``RUN_DIR/figures/``. Several: one figure per quantity with
every run overlaid, a legend naming the settings that differ (from their ``config.yaml``), in
``--out`` (default: ``figures/`` in their common parent directory, e.g. a sweep's directory).
A campaign directory (B robots, see :mod:`nnmpc.report.data`) gets the distributions over its
robots in its own ``figures/``.

Figures (:data:`nnmpc.report.figures.FIGURES`): path3d, xyz, tracking_error, link_distances,
inputs, joints, joint_prediction, forecast_error, adaptation, link_mass, solve_time; campaigns:
campaign_metrics, campaign_tracking. Each is titled, in one line, with the scenario and what the
command line changed (:mod:`nnmpc.report.titles`); ``caption.txt`` beside them holds the full
settings. A figure with nothing to show is skipped with a logged note.

Exit status 2, with the file and the reason, when an input is missing or unreadable.
"""

from __future__ import annotations

import argparse
import logging
import os
from collections.abc import Sequence
from pathlib import Path

from nnmpc.report.campaign import CAMPAIGN_FIGURES
from nnmpc.report.data import ReportInputError, RunData, load_run
from nnmpc.report.figures import FIGURES, Context, Skip
from nnmpc.report.titles import label_runs, write_caption

log = logging.getLogger(__name__)

__all__ = ["CAMPAIGN_FIGURES", "FIGURES", "ReportInputError", "main", "write_report"]


def _save(figures: dict, runs: list[RunData], ctx: Context, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fn in figures.items():
        result = fn(runs, ctx)
        if isinstance(result, Skip):
            log.info("skipped %s: %s", name, result.reason)
            continue
        p = out / f"{name}.png"
        result.savefig(p)
        paths.append(p)
    log.info("wrote %d figures to %s", len(paths), out)
    return paths


def default_out(run_dirs: Sequence[Path]) -> Path:
    """``RUN_DIR/figures`` for one run, ``<common parent>/figures`` for several."""
    if len(run_dirs) == 1:
        return Path(run_dirs[0]) / "figures"
    parent = Path(os.path.commonpath([str(Path(p).resolve()) for p in run_dirs]))
    return parent / "figures"


def write_report(run_dirs: str | Path | Sequence[str | Path], out: str | Path | None = None) -> list[Path]:
    """Write the figures of one run, an overlay of several, and each campaign's distributions;
    returns the PNG paths. Raises :class:`ReportInputError` naming a bad input file."""
    import matplotlib

    matplotlib.use("Agg")
    dirs = [Path(run_dirs)] if isinstance(run_dirs, (str, Path)) else [Path(p) for p in run_dirs]
    if not dirs:
        raise ReportInputError("no run directory given")
    loaded = [load_run(d) for d in dirs]
    runs = [r for r in loaded if not r.is_campaign]
    paths: list[Path] = []
    if runs:
        title, settings = label_runs(runs)
        target = Path(out) if out is not None else default_out([r.path for r in runs])
        figures = _save(FIGURES, runs, Context(title, settings), target)
        write_caption(runs, title, settings, figures, target)
        paths += figures
    for camp in (r for r in loaded if r.is_campaign):
        title, settings = label_runs([camp])
        target = Path(out) / camp.path.name if out is not None and len(loaded) > 1 else (
            Path(out) if out is not None else camp.path / "figures")
        figures = _save(CAMPAIGN_FIGURES, [camp], Context(title, settings), target)
        write_caption([camp], title, settings, figures, target)
        paths += figures
    return paths


def main(argv: list[str] | None = None) -> None:
    """Console script ``nnmpc-report RUN_DIR [RUN_DIR …] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="nnmpc-report", description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run (or campaign) directories written by nnmpc-run")
    ap.add_argument("--out", default=None, help="where the PNGs go (default: RUN_DIR/figures; for several runs "
                                                "figures/ in their common parent)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        paths = write_report(args.run_dirs, args.out)
    except ReportInputError as exc:
        ap.exit(2, f"nnmpc-report: {exc}\n")
    for p in paths:
        log.info("%s", p)
