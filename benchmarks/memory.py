"""Steadiness over a long run (issue 6): resident memory at sample 1,000 and 10,000.

    .venv/bin/python benchmarks/memory.py                       # S2, 10,000 samples, with and without the recording
    .venv/bin/python benchmarks/memory.py --recording on        # only the recorded run (~15 min)
    .venv/bin/python benchmarks/memory.py --samples 2000        # a shorter check

The scenario is the default S2 (rectangle + moving sphere) stretched to ``samples`` periods: the
rectangle's lap count is raised so that the reference keeps moving for the whole run. No autograd
graph or log buffer may be kept across samples, so memory must stay flat. Each configuration runs in
its own child process (a fresh interpreter, so that one run's high-water marks do not hide the
other's); the recording is written to a temporary run directory (it streams to disk). Readings are
merged into benchmarks/results/memory.json under "recording" and "no_recording".
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import RESULTS, print_table, write_json

T = 0.5          # sample time, s (conf/config.yaml)
HOLD = 10.0      # S2's initial hold, s
LAP_S = 50.0     # one lap of the S1/S2 rectangle at 0.04 m/s, s


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def marks_for(samples: int) -> list[int]:
    base = {100, 500, 1_000, samples // 2, samples}
    base |= {m for m in range(2_000, samples, 2_000)}
    return sorted(m for m in base if 1 <= m <= samples)


def child(samples: int, recording: bool) -> dict[str, object]:
    """One closed-loop run in this process; returns its readings."""
    from _common import setup
    from hydra import compose, initialize_config_dir

    from nnmpc.runner import CONF_DIR, recording_observer
    from nnmpc.sim.closed_loop import run_closed_loop

    setup(1)
    marks = set(marks_for(samples))
    readings: dict[int, float] = {}

    def on_sample(k: int) -> None:
        if k + 1 in marks:
            readings[k + 1] = rss_mib()
            print(f"[{'recording' if recording else 'no recording'}] sample {k + 1}: RSS {readings[k + 1]:.1f} MiB",
                  file=sys.stderr, flush=True)

    duration = samples * T
    laps = max((duration - HOLD) / LAP_S, 2.0)
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=rectangle_dynamic", f"scenario.duration={duration}",
                                           f"scenario.reference.laps={laps}", "progress=false",
                                           f"run_dir={tmp}", f"logger.enabled={recording}"])
        metrics = run_closed_loop(cfg, Path(tmp), progress=False, on_sample=on_sample,
                                  observers=[recording_observer(cfg, Path(tmp))])
        rrd = Path(tmp) / "run.rrd"
        rrd_mib, chunks = 0.0, 0
        if rrd.exists():
            from rerun.chunk import RrdReader

            rrd_mib = rrd.stat().st_size / 2**20
            chunks = sum(1 for _ in RrdReader(rrd).stream())
    rows = [{"sample": k, "rss_mib": round(v, 2)} for k, v in sorted(readings.items())]
    out: dict[str, object] = {"samples": samples, "scenario": "rectangle_dynamic", "rows": rows,
                              "recording_mib": round(rrd_mib, 2), "recording_chunks": chunks,
                              "wall_time_s": round(float(metrics["wall_time_s"]), 1),
                              "ms_per_sample": round(1e3 * float(metrics["wall_time_s"]) / samples, 1)}
    if 1_000 in readings and max(readings) > 1_000:
        last = max(readings)
        out["rss_1000_mib"] = round(readings[1_000], 2)
        out[f"rss_{last}_mib"] = round(readings[last], 2)
        out["growth_mib"] = round(readings[last] - readings[1_000], 2)
        out["growth_mib_per_1000"] = round((readings[last] - readings[1_000]) / ((last - 1_000) / 1_000), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--recording", choices=["on", "off", "both"], default="both",
                    help="with the Rerun recording, without it, or both (one child process each)")
    ap.add_argument("--no-logger", action="store_true", help="same as --recording off")
    ap.add_argument("--child", choices=["on", "off"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.samples, args.child == "on")))
        return
    which = ["off"] if args.no_logger else {"on": ["on"], "off": ["off"], "both": ["on", "off"]}[args.recording]
    path = RESULTS / "memory.json"
    try:
        results = json.loads(path.read_text())
    except (OSError, ValueError):
        results = {}
    results = {k: v for k, v in results.items() if k in ("recording", "no_recording")}
    for mode in which:
        proc = subprocess.run([sys.executable, __file__, "--samples", str(args.samples), "--child", mode],
                              stdout=subprocess.PIPE, text=True, check=True)
        results["recording" if mode == "on" else "no_recording"] = json.loads(proc.stdout.strip().splitlines()[-1])

    table = []
    for key in ("recording", "no_recording"):
        if key in results:
            r = results[key]
            for row in r["rows"]:
                table.append({"run": key, "sample": row["sample"], "rss_mib": row["rss_mib"]})
    print_table(table, ["run", "sample", "rss_mib"])
    print()
    for key in ("recording", "no_recording"):
        if key in results:
            r = results[key]
            extra = ""
            if key == "recording":
                extra = f"; recording {r['recording_mib']:.1f} MiB in {r['recording_chunks']} chunks"
            growth = (f"growth 1,000 -> {r['samples']}: {r['growth_mib']:.1f} MiB ({r['growth_mib_per_1000']:.2f} MiB "
                      f"per 1,000 samples)" if "growth_mib" in r else "no growth figure (run too short)")
            print(f"{key}: {growth}{extra}; {r['ms_per_sample']:.0f} ms/sample")
    out = write_json("memory", results)
    print(f"JSON: {out}")


if __name__ == "__main__":
    main()
