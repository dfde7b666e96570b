"""Steadiness over a long run (issue 6): resident memory at sample 1,000 and 10,000.

    .venv/bin/python benchmarks/memory.py                 # S0 stretched to 10,000 samples (~10 min)
    .venv/bin/python benchmarks/memory.py --samples 2000  # a shorter check

No autograd graph or log buffer may be kept across samples: memory must stay flat. The recording
is written to a temporary run directory (it streams to disk).
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from _common import print_table, setup, write_json
from hydra import compose, initialize_config_dir

from nnmpc.loop import run_closed_loop
from nnmpc.runner import CONF_DIR


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--no-logger", action="store_true", help="run without the Rerun recording")
    args = ap.parse_args()
    setup(1)
    marks = sorted({100, 500, 1_000, 1_500, args.samples // 2, args.samples} & set(range(1, args.samples + 1)))
    readings: dict[int, float] = {}

    def on_sample(k: int) -> None:
        if k + 1 in marks:
            readings[k + 1] = rss_mib()
            print(f"sample {k + 1}: RSS {readings[k + 1]:.1f} MiB", flush=True)

    duration = args.samples * 0.5
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=reach", f"scenario.duration={duration}", "progress=false",
                                           f"run_dir={tmp}", f"logger.enabled={not args.no_logger}"])
        metrics = run_closed_loop(cfg, Path(tmp), progress=False, on_sample=on_sample)
        rrd = Path(tmp) / "run.rrd"
        rrd_mib = rrd.stat().st_size / 2**20 if rrd.exists() else 0.0
    rows = [{"sample": k, "rss_mib": v} for k, v in sorted(readings.items())]
    print_table(rows, ["sample", "rss_mib"])
    base = 1_000 if 1_000 in readings and 1_000 < max(readings) else min(readings)
    growth = readings[max(readings)] - readings[base]
    print(f"\ngrowth from sample {base} to {max(readings)}: {growth:.1f} MiB; recording {rrd_mib:.1f} MiB; "
          f"wall {metrics['wall_time_s']:.0f} s")
    path = write_json("memory", {"rows": rows, "growth_mib": growth, "recording_mib": rrd_mib,
                                 "wall_time_s": metrics["wall_time_s"]})
    print(f"JSON: {path}")


if __name__ == "__main__":
    main()
