"""Campaign throughput (issue 13): robot-samples per second of one batched closed loop of B robots,
against B = 1 runs one after another in the same process.

    .venv/bin/python benchmarks/campaign.py                              # B = 1, 16, 256, 1024
    .venv/bin/python benchmarks/campaign.py --batches 1,16,64 --samples 4
    .venv/bin/python benchmarks/campaign.py --device cuda                # where CUDA is present

Each configuration runs ``--experiment`` (default campaign_s2: S2 with drawn cube, sphere phase and
start posture) for ``--warmup`` + ``--samples`` samples with the recording off; a sample's time is
the thread CPU time between two completed samples (the loop runs in this thread with one torch
thread, so other load on a shared machine does not count), and wall time beside it (on CUDA
only wall time means anything). Rate = B / median sample time. The sequential rate is that of B = 1
runs of robots 0, 1, … in sequence. Bar: the batch ≥ 10× the sequential rate at B = 256.

Writes ``benchmarks/results/campaign.json``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from _common import print_table, setup, write_json


def _samples(cfg, robots: list[int], warmup: int, device: str) -> tuple[list[float], list[float]]:
    """Thread CPU and wall seconds of each timed sample of one closed loop of ``robots``."""
    import torch

    from nnmpc.sim.campaign import draw_scenarios
    from nnmpc.sim.closed_loop import run_closed_loop

    draws = draw_scenarios(cfg, robots)
    cpu: list[float] = []
    wall: list[float] = []
    last = [time.thread_time(), time.perf_counter()]

    def on_sample(k: int) -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        now = [time.thread_time(), time.perf_counter()]
        if k >= warmup:
            cpu.append(now[0] - last[0])
            wall.append(now[1] - last[1])
        last[:] = now

    with tempfile.TemporaryDirectory() as d:
        run_closed_loop(cfg, Path(d), progress=False, on_sample=on_sample, scenarios=draws)
    return cpu, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,16,256,1024", help="comma-separated B")
    ap.add_argument("--samples", type=int, default=6, help="timed samples per configuration")
    ap.add_argument("--warmup", type=int, default=2, help="samples before timing starts")
    ap.add_argument("--sequential", type=int, default=4, help="B = 1 runs in sequence for the baseline")
    ap.add_argument("--experiment", default="campaign_s2")
    ap.add_argument("--device", default="cpu", help="campaign.device (cpu, cuda, cuda:N)")
    ap.add_argument("--override", action="append", default=[], help="extra Hydra override (repeatable)")
    args = ap.parse_args()
    setup()
    from hydra import compose, initialize_config_dir

    from nnmpc.runner import CONF_DIR

    batches = [int(b) for b in args.batches.split(",")]
    n = args.warmup + args.samples

    def cfg_for(robots: int):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose("config", overrides=[f"experiment={args.experiment}", f"campaign.robots={robots}",
                                               f"campaign.device={args.device}", "logger.enabled=false",
                                               "progress=false", *args.override])
        cfg.scenario.duration = n * float(cfg.sample_time) + 1e-6
        return cfg

    seq_cpu: list[float] = []
    seq_wall: list[float] = []
    for b in range(args.sequential):
        c, w = _samples(cfg_for(1), [b], args.warmup, args.device)
        seq_cpu += c
        seq_wall += w
    seq_rate = 1.0 / statistics.median(seq_cpu)
    seq_rate_wall = 1.0 / statistics.median(seq_wall)
    rows = [{"B": f"1 x {args.sequential} in sequence", "sample_ms": 1e3 * statistics.median(seq_cpu),
             "sample_wall_ms": 1e3 * statistics.median(seq_wall), "robot_samples_per_s": seq_rate,
             "robot_samples_per_s_wall": seq_rate_wall, "speedup": 1.0, "speedup_wall": 1.0}]
    for batch in batches:
        cpu, wall = _samples(cfg_for(batch), list(range(batch)), args.warmup, args.device)
        rate, rate_wall = batch / statistics.median(cpu), batch / statistics.median(wall)
        rows.append({"B": batch, "sample_ms": 1e3 * statistics.median(cpu),
                     "sample_wall_ms": 1e3 * statistics.median(wall), "robot_samples_per_s": rate,
                     "robot_samples_per_s_wall": rate_wall, "speedup": rate / seq_rate,
                     "speedup_wall": rate_wall / seq_rate_wall})
        print(f"B={batch}: {rows[-1]['sample_ms']:.1f} ms per sample (thread CPU), {rate:.1f} robot-samples/s, "
              f"{rate / seq_rate:.1f}x sequential", flush=True)
    columns = ["B", "sample_ms", "robot_samples_per_s", "speedup", "sample_wall_ms", "robot_samples_per_s_wall",
               "speedup_wall"]
    print_table(rows, columns)
    at256 = next((r for r in rows if r["B"] == 256), None)
    bar = None if at256 is None else bool(at256["speedup"] >= 10.0)  # type: ignore[operator]
    if bar is not None:
        print(f"bar (B = 256 ≥ 10x sequential, thread CPU): {'met' if bar else 'NOT met'}")
    path = write_json("campaign", {"experiment": args.experiment, "device": args.device, "samples": args.samples,
                                   "warmup": args.warmup, "overrides": args.override, "rows": rows,
                                   "bar_256_met": bar})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
