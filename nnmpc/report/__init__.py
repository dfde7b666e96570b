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

A run that did not finish (``complete`` false, or a SIGKILLed run's snapshot) is drawn with
``partial: K of N samples`` in every title. Each PNG is written atomically (a temporary file,
then renamed), so an interrupted report leaves whole figures only.

Exit status 2, with the file and the reason, when an input is missing or unreadable; 4 when
``--out`` cannot be written (read-only, full); 130 on Ctrl-C or SIGTERM (the figures written so
far are whole and listed).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nnmpc.errors import EXIT_INTERRUPTED, EXIT_OUTPUT_ERROR, OutputError, output_error
from nnmpc.report.campaign import CAMPAIGN_FIGURES
from nnmpc.report.data import ReportInputError, RunData, load_run
from nnmpc.report.figures import FIGURES, Context, Skip
from nnmpc.report.titles import label_runs, write_caption

log = logging.getLogger(__name__)

__all__ = ["CAMPAIGN_FIGURES", "FIGURES", "ReportInputError", "main", "write_report"]


def _save_png(fig: Any, path: Path) -> None:
    """``fig`` as ``path``, atomically: a temporary file beside it, then renamed over it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _save(figures: dict, runs: list[RunData], ctx: Context, out: Path, paths: list[Path]) -> None:
    """Draw ``figures`` and write each into ``out``, appending its path to ``paths`` once whole."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise output_error(out, exc, _kept(paths)) from exc
    before = len(paths)
    for name, fn in figures.items():
        result = fn(runs, ctx)
        if isinstance(result, Skip):
            log.info("skipped %s: %s", name, result.reason)
            continue
        p = out / f"{name}.png"
        try:
            _save_png(result, p)
        except OSError as exc:
            raise output_error(p, exc, _kept(paths)) from exc
        paths.append(p)
    log.info("wrote %d figures to %s", len(paths) - before, out)


def _kept(paths: list[Path]) -> str:
    if not paths:
        return "no figure was written"
    return f"{len(paths)} whole figure(s) were written before it: {', '.join(p.name for p in paths)}"


def _caption(runs: list[RunData], title: str, settings: list[str], figures: list[Path], out: Path,
             paths: list[Path]) -> None:
    """``caption.txt`` beside the figures (:func:`~nnmpc.report.titles.write_caption`)."""
    try:
        write_caption(runs, title, settings, figures, out)
    except OSError as exc:
        raise output_error(out / "caption.txt", exc, _kept(paths)) from exc


def _partial_title(title: str, runs: list[RunData]) -> str:
    """The title, with what is partial: ``… — partial: 50 of 220 samples`` (one run), or the
    partial runs' directories (several)."""
    notes = [(r.path.name, r.partial) for r in runs if r.partial]
    if not notes:
        return title
    if len(runs) == 1:
        return f"{title} — {notes[0][1]}"
    return f"{title} — " + "; ".join(f"{name} {note}" for name, note in notes)


def default_out(run_dirs: Sequence[Path]) -> Path:
    """``RUN_DIR/figures`` for one run, ``<common parent>/figures`` for several."""
    if len(run_dirs) == 1:
        return Path(run_dirs[0]) / "figures"
    parent = Path(os.path.commonpath([str(Path(p).resolve()) for p in run_dirs]))
    return parent / "figures"


def write_report(run_dirs: str | Path | Sequence[str | Path], out: str | Path | None = None,
                 paths: list[Path] | None = None) -> list[Path]:
    """Write the figures of one run, an overlay of several, and each campaign's distributions;
    returns the PNG paths (also appended to ``paths`` as each is written, so a caller that is
    interrupted knows what is whole). Raises :class:`ReportInputError` naming a bad input file,
    :class:`~nnmpc.errors.OutputError` when a figure cannot be written."""
    import matplotlib

    matplotlib.use("Agg")
    dirs = [Path(run_dirs)] if isinstance(run_dirs, (str, Path)) else [Path(p) for p in run_dirs]
    if not dirs:
        raise ReportInputError("no run directory given")
    loaded = [load_run(d) for d in dirs]
    runs = [r for r in loaded if not r.is_campaign]
    paths = [] if paths is None else paths
    if runs:
        title, settings = label_runs(runs)
        target = Path(out) if out is not None else default_out([r.path for r in runs])
        before, title = len(paths), _partial_title(title, runs)
        _save(FIGURES, runs, Context(title, settings), target, paths)
        _caption(runs, title, settings, paths[before:], target, paths)
    for camp in (r for r in loaded if r.is_campaign):
        title, settings = label_runs([camp])
        target = Path(out) / camp.path.name if out is not None and len(loaded) > 1 else (
            Path(out) if out is not None else camp.path / "figures")
        before, title = len(paths), _partial_title(title, [camp])
        _save(CAMPAIGN_FIGURES, [camp], Context(title, settings), target, paths)
        _caption([camp], title, settings, paths[before:], target, paths)
    return paths


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> None:
    """Console script ``nnmpc-report RUN_DIR [RUN_DIR …] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="nnmpc-report", description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run (or campaign) directories written by nnmpc-run")
    ap.add_argument("--out", default=None, help="where the PNGs go (default: RUN_DIR/figures; for several runs "
                                                "figures/ in their common parent)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    paths: list[Path] = []
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        write_report(args.run_dirs, args.out, paths)
    except ReportInputError as exc:
        ap.exit(2, f"nnmpc-report: {exc}\n")
    except OutputError as exc:
        ap.exit(EXIT_OUTPUT_ERROR, f"nnmpc-report: error: {exc}\n")
    except KeyboardInterrupt:
        sys.stderr.write(f"\nnnmpc-report: interrupted; {_kept(paths)}\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
    finally:
        signal.signal(signal.SIGTERM, previous)
    for p in paths:
        log.info("%s", p)
