"""Run directories: unique per run, one live process each, no mixing of two runs' files."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from nnmpc import runner
from nnmpc.errors import ConfigError, RunDirectoryError
from nnmpc.rundir import LOCK_NAME, claim_run_dir, held_lock, register_resolvers, run_dir_name
from nnmpc.runner import CONF_DIR

BIN = Path(sys.executable).parent


def test_default_run_directory_has_microseconds_and_the_process_id():
    register_resolvers()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
        given = compose("config", overrides=["run_dir=somewhere"], return_hydra_config=True)
    name = str(cfg.hydra.run.dir)
    assert re.fullmatch(rf"outputs/\d{{4}}-\d\d-\d\d/\d\d-\d\d-\d\d-\d{{6}}_{os.getpid()}", name), name
    assert given.hydra.run.dir == "somewhere"  # run_dir=... is Hydra's directory too
    assert run_dir_name(pid=1) != run_dir_name(pid=2)


def test_two_runs_started_together_get_their_own_directories(tmp_path):
    cmd = [str(BIN / "nnmpc-run"), "scenario=reach", "scenario.duration=1", "progress=false"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    dirs = sorted(tmp_path.glob("outputs/*/*"))
    assert len(dirs) == 2
    for d in dirs:
        assert json.loads((d / "metrics.json").read_text())["samples"] == 2
        verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(d / "run.rrd")], capture_output=True,
                                text=True)
        assert verify.returncode == 0, verify.stderr
        assert not (d / LOCK_NAME).exists()


def _holder(path: Path) -> subprocess.Popen:
    code = textwrap.dedent(f"""
        import sys, time
        from nnmpc.rundir import claim_run_dir
        claim_run_dir({str(path)!r})
        print("ready", flush=True)
        time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def test_a_live_process_holds_its_directory_and_a_dead_one_does_not(tmp_path):
    proc = _holder(tmp_path / "run")
    try:
        with pytest.raises(RunDirectoryError, match=rf"in use by process {proc.pid} on"):
            claim_run_dir(tmp_path / "run")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert (tmp_path / "run" / LOCK_NAME).exists()  # a stale lock, left by the killed process ...
    lock = claim_run_dir(tmp_path / "run")  # ... is taken over
    assert lock.held and not lock.created
    lock.release()
    assert not (tmp_path / "run" / LOCK_NAME).exists()


def test_another_runs_files_are_refused_unless_overwrite(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "metrics.json").write_text("{}")
    (d / "notes.txt").write_text("mine")
    with pytest.raises(RunDirectoryError, match=r"holds another run's files \(metrics.json\).*overwrite=true"):
        claim_run_dir(d)
    assert (d / "metrics.json").exists() and held_lock(d) is None
    lock = claim_run_dir(d, overwrite=True)
    assert lock.removed == ["metrics.json"] and not (d / "metrics.json").exists() and (d / "notes.txt").exists()
    lock.release()


def test_discard_removes_only_what_the_claim_created(tmp_path):
    lock = claim_run_dir(tmp_path / "outputs" / "day" / "run")
    (lock.path / "config.yaml").write_text("x")
    lock.discard()
    assert not (tmp_path / "outputs").exists()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "mine.txt").write_text("x")
    lock = claim_run_dir(tmp_path / "kept")
    lock.discard()
    assert (tmp_path / "kept" / "mine.txt").exists()


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["scenario=reach", "progress=false", "logger.enabled=false", *overrides])


def test_rerunning_into_a_finished_run_is_refused_and_overwrite_replaces_it(tmp_path):
    runner.run(_cfg("scenario.duration=1", f"run_dir={tmp_path}"))
    before = (tmp_path / "metrics.json").read_text()
    with pytest.raises(RunDirectoryError, match="holds another run's files"):
        runner.run(_cfg("scenario.duration=1.5", f"run_dir={tmp_path}"))
    assert (tmp_path / "metrics.json").read_text() == before and (tmp_path / "config.yaml").exists()
    m = runner.run(_cfg("scenario.duration=1.5", f"run_dir={tmp_path}", "overwrite=true"))
    assert m["samples"] == 3 and json.loads((tmp_path / "metrics.json").read_text())["samples"] == 3


def test_a_user_error_during_the_run_removes_the_directory_it_made(tmp_path, monkeypatch):
    import nnmpc.sim.closed_loop

    def fail(*args, **kwargs):
        raise ConfigError("solver.x=1 is invalid: allowed nothing")

    monkeypatch.setattr(nnmpc.sim.closed_loop, "run_closed_loop", fail)
    with pytest.raises(ConfigError):
        runner.run(_cfg("scenario.duration=1", f"run_dir={tmp_path / 'new' / 'run'}"))
    assert not (tmp_path / "new").exists()
    with pytest.raises(ConfigError):
        runner.run(_cfg("scenario.duration=1", f"run_dir={tmp_path}"))
    assert list(tmp_path.iterdir()) == []  # an existing directory keeps only what it had


def test_interrupt_handler_stops_once_then_protects_the_writes():
    with runner._interrupts() as signals:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)  # the run is stopping: ignored
        time.sleep(0.1)
        assert signals.received == 2
    with runner._interrupts(final=True) as signals:
        os.kill(os.getpid(), signal.SIGINT)  # the final writes: only counted
        time.sleep(0.1)
        assert signals.received == 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
