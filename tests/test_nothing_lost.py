"""Nothing is lost (issue 10, item 4): results are written before the recording is closed, a
second Ctrl-C cannot interrupt the final writes, and a SIGKILL loses at most the last snapshot."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from rerun.chunk import RrdReader

from nnmpc.errors import RecordingError
from nnmpc.runner import CONF_DIR, run
from nnmpc.sim.closed_loop import deferred_signals
from nnmpc.sim.history import History
from nnmpc.viz.rerun_logger import RerunLogger

ROOT = Path(CONF_DIR).parent


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["scenario=reach", "scenario.duration=3", "progress=false",
                                           f"run_dir={tmp_path}", *overrides])


def test_a_recording_that_cannot_be_closed_loses_no_results(tmp_path, monkeypatch):
    def broken_close(self):
        raise RuntimeError("sink gone")

    monkeypatch.setattr(RerunLogger, "close", broken_close)
    with pytest.raises(RecordingError, match="sink gone; metrics.json and timeseries.npz are complete"):
        run(_cfg(tmp_path))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is True and m["samples"] == 6 and "sink gone" in m["recording_error"]
    assert len(np.load(tmp_path / "timeseries.npz")["t"]) == 6


def test_a_viewer_that_stops_answering_does_not_hang_the_run(tmp_path, monkeypatch):
    """A live sink that never takes the data: each flush waits ``logger.timeout`` s, warns once, and
    the run finishes with its results (the close's timeout becomes the recording error)."""
    import rerun as rr

    def stuck(self, *, timeout_sec=1e38):
        assert timeout_sec < 60, "a flush without a bounded wait would hang here"
        raise TimeoutError(f"flush did not finish within {timeout_sec} s")

    monkeypatch.setattr(rr.RecordingStream, "flush", stuck)
    with pytest.raises(RecordingError, match="flush did not finish within 0.5 s"):
        run(_cfg(tmp_path, "logger.timeout=0.5", "logger.flush_every=2"))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is True and m["samples"] == 6


def test_signals_are_held_back_during_the_final_writes():
    with deferred_signals() as received:
        os.kill(os.getpid(), signal.SIGINT)  # would raise KeyboardInterrupt here without the guard
        time.sleep(0.05)
    assert received == [signal.SIGINT]
    with pytest.raises(KeyboardInterrupt):  # the handler is back afterwards
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)


def test_a_second_ctrl_c_during_the_final_writes_cannot_lose_them(tmp_path, monkeypatch):
    save = History.save

    def save_with_a_second_ctrl_c(self, path, arrays=None):
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the results are being written
        time.sleep(0.05)
        save(self, path, arrays)

    def first_ctrl_c(k):
        if k == 3:
            monkeypatch.setattr(History, "save", save_with_a_second_ctrl_c)
            raise KeyboardInterrupt("first Ctrl-C")

    from nnmpc.sim.closed_loop import run_closed_loop

    with pytest.raises(KeyboardInterrupt):
        run_closed_loop(_cfg(tmp_path), tmp_path, progress=False, on_sample=first_ctrl_c)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is False and m["samples"] == 4 and "first Ctrl-C" in m["error"]
    assert len(np.load(tmp_path / "timeseries.npz")["t"]) == 4


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_a_sigkill_loses_at_most_the_last_snapshot(tmp_path):
    exe = Path(sys.executable).parent / "nnmpc-run"
    proc = subprocess.Popen([str(exe), "scenario=rectangle_static", f"run_dir={tmp_path}", "progress=false",
                             f"hydra.run.dir={tmp_path}", "snapshot_every=5", "logger.flush_every=5"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = tmp_path / "metrics.json"
    deadline = time.time() + 180
    seen = 0
    while time.time() < deadline and seen < 15:
        time.sleep(0.2)
        if metrics.exists():
            seen = json.loads(metrics.read_text()).get("samples", 0)
    proc.kill()
    proc.wait(timeout=30)
    assert seen >= 15, "no snapshot appeared in time"
    m = json.loads(metrics.read_text())
    assert m["complete"] is False and m["samples"] >= 15 and m["samples"] % 5 == 0
    ts = np.load(tmp_path / "timeseries.npz")
    assert len(ts["t"]) == m["samples"] and np.isfinite(ts["theta"]).all()
    # the recording has no footer after a SIGKILL, but the chunks flushed with the snapshots read back
    steps = set()
    for chunk in RrdReader(tmp_path / "run.rrd").stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == "/plots/tracking/D_P" and "step" in batch.schema.names:
            steps.update(batch.column("step").to_pylist())
    assert len(steps) >= m["samples"]


def _enospc(path, obj):
    import errno

    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_at_the_final_metrics_write_keeps_the_loops_results(tmp_path, monkeypatch):
    import nnmpc.runner as runner_module
    from nnmpc.errors import OutputError

    monkeypatch.setattr(runner_module, "write_json_atomic", _enospc)  # the runner's final write only
    with pytest.raises(OutputError) as info:
        run(_cfg(tmp_path, "logger.enabled=false"))
    msg = str(info.value)
    assert msg.startswith(f"cannot write {tmp_path / 'metrics.json'}: No space left on device; kept in {tmp_path}")
    assert "metrics.json (complete, as the loop last wrote it) and timeseries.npz" in msg
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is True and m["samples"] == 6 and "wall_time_s" in m
    assert (tmp_path / "config.yaml").exists() and (tmp_path / "timeseries.npz").exists()


def test_a_full_disk_in_the_loop_says_the_metrics_kept_are_partial(tmp_path, monkeypatch):
    import nnmpc.sim.observers as loop
    from nnmpc.errors import OutputError

    real = loop.write_json_atomic
    calls = {"n": 0}

    def full_after_first(path, obj):
        calls["n"] += 1
        if calls["n"] > 1:
            _enospc(path, obj)
        return real(path, obj)

    monkeypatch.setattr(loop, "write_json_atomic", full_after_first)
    with pytest.raises(OutputError) as info:
        run(_cfg(tmp_path, "logger.enabled=false", "snapshot_every=2", "snapshot_seconds=1000"))
    assert "metrics.json (partial, complete=false: 2 of 6 samples" in str(info.value), str(info.value)
    assert json.loads((tmp_path / "metrics.json").read_text())["complete"] is False


def test_the_console_script_exits_4_with_one_line_on_a_full_disk(tmp_path, monkeypatch, capsys):
    import nnmpc.runner as runner_module
    from nnmpc.errors import EXIT_OUTPUT_ERROR

    monkeypatch.setattr(runner_module, "write_json_atomic", _enospc)
    monkeypatch.setattr(sys, "argv", ["nnmpc-run", "scenario=reach", "scenario.duration=1", "progress=false",
                                      "logger.enabled=false", f"run_dir={tmp_path}"])
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}  # main() installs its own
    try:
        with pytest.raises(SystemExit) as info:
            runner_module.main()
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    assert info.value.code == EXIT_OUTPUT_ERROR
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "nnmpc-run: error: cannot write" in err and "No space left on device" in err
