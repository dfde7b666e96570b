"""Start-up of ``nnmpc-run`` (README "Start-up"): ``import nnmpc.runner``, the time to the first
sample and the whole process, medians of ``--repeats`` fresh processes, one thread.

    .venv/bin/python benchmarks/startup.py                                # S1, recording on and off
    .venv/bin/python benchmarks/startup.py --solver pgn pgn_codegen       # per solver
    .venv/bin/python benchmarks/startup.py --trees ../main-before .       # two source trees, alternated

Each process is ``nnmpc-run`` itself (:func:`nnmpc.cli.run_main`, exiting as the console script
does) with one hook: the start of its first sample (``nnmpc.sim.closed_loop._sample``) is stamped
on stderr. Times are from just before the process is started to that stamp and to its exit.
``--trees`` puts each tree first on ``PYTHONPATH`` in turn (before/after comparisons on a shared
machine: alternate, in the same session). Readings go to benchmarks/results/startup.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import print_table, write_json

#: the child: nnmpc-run with the first sample's start stamped on stderr
CHILD = """import sys, time
import nnmpc.sim.closed_loop as cl
sample = cl._sample
def first(*args, **kwargs):
    cl._sample = sample
    sys.stderr.write(f"FIRST_SAMPLE {time.time()!r}\\n")
    return sample(*args, **kwargs)
cl._sample = first
sys.argv = ["nnmpc-run", *sys.argv[1:]]
from nnmpc.cli import run_main
run_main()
"""

IMPORT = "import time; t = time.perf_counter(); import nnmpc.runner; print(time.perf_counter() - t)"


def _env(tree: str | None) -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(tree).resolve()), *filter(None, [env.get("PYTHONPATH")])])
    return env


def import_time(tree: str | None) -> float:
    with tempfile.TemporaryDirectory() as tmp:  # not the working directory: ``-c`` puts it before PYTHONPATH
        out = subprocess.run([sys.executable, "-c", IMPORT], env=_env(tree), capture_output=True, text=True,
                             check=True, cwd=tmp)
    return float(out.stdout.strip())


def run_once(tree: str | None, overrides: list[str]) -> tuple[float, float]:
    """(s to the first sample, s to the process's exit) of one ``nnmpc-run``."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        done = subprocess.run([sys.executable, "-c", CHILD, *overrides, f"run_dir={tmp}/run", "progress=false"],
                              env=_env(tree), capture_output=True, text=True, cwd=tmp)
        t1 = time.time()
    if done.returncode != 0:
        raise SystemExit(f"nnmpc-run {' '.join(overrides)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    stamp = next(float(ln.split()[1]) for ln in done.stderr.splitlines() if ln.startswith("FIRST_SAMPLE "))
    return stamp - t0, t1 - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiment", default="paper_fig6")
    ap.add_argument("--solver", nargs="+", default=[None], help="solver choices (default: the config's)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trees", nargs="+", default=[None], help="source trees to compare (default: as installed)")
    args = ap.parse_args()
    cases = [(solver, rec) for solver in args.solver for rec in (True, False)]
    readings: dict[tuple, list[tuple[float, float]]] = {}
    imports: dict[str | None, list[float]] = {}
    for _ in range(args.repeats):
        for tree in args.trees:  # alternated: a shared machine's load falls on every tree alike
            imports.setdefault(tree, []).append(import_time(tree))
            for solver, rec in cases:
                overrides = [f"experiment={args.experiment}", f"logger.enabled={str(rec).lower()}"]
                overrides += [f"solver={solver}"] if solver else []
                readings.setdefault((tree, solver, rec), []).append(run_once(tree, overrides))
    rows = []
    for (tree, solver, rec), r in readings.items():
        rows.append({"tree": tree or "installed", "solver": solver or "(config)", "recording": rec,
                     "import_s": statistics.median(imports[tree]),
                     "first_sample_s": statistics.median(x[0] for x in r),
                     "process_s": statistics.median(x[1] for x in r)})
    print_table(rows, ["tree", "solver", "recording", "import_s", "first_sample_s", "process_s"])
    path = write_json("startup", {"experiment": args.experiment, "repeats": args.repeats, "rows": rows})
    print(f"written to {path}")


if __name__ == "__main__":
    main()
