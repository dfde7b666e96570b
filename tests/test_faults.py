"""Faults during a run: each is survived, with finite bounded voltages, and made visible."""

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

from nnmpc.runner import CONF_DIR, run

ROOT = Path(CONF_DIR).parent


def _run(tmp_path, *overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=rectangle_dynamic", "scenario.duration=14", "progress=false",
                                           f"run_dir={tmp_path}", *overrides])
    metrics = run(cfg)
    ts = dict(np.load(tmp_path / "timeseries.npz"))
    assert metrics["complete"] is True and metrics["samples"] == 28
    v = ts["u"]
    assert np.isfinite(v).all() and np.abs(v).max() <= 24.0
    return metrics, ts


def _timeline_events(tmp_path) -> list[str]:
    texts = []
    for chunk in RrdReader(tmp_path / "run.rrd").stream():
        if str(chunk.entity_path) == "/events":
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if "Text" in name or "text" in name:
                    for cell in batch.column(name).to_pylist():
                        texts.extend(cell if isinstance(cell, list) else [cell])
    return [str(t) for t in texts]


def _has_event(metrics, tmp_path, needle: str) -> None:
    assert any(needle in e["event"] for e in metrics["events"]), metrics["events"]
    assert any(needle in t for t in _timeline_events(tmp_path)), _timeline_events(tmp_path)


def test_joint_measurement_noise(tmp_path):
    m, ts = _run(tmp_path, "+scenario.faults.joint_noise_std=0.001")
    assert m["collisions"] == 0 and m["tracking_rmse_m"] < 0.5


def test_missing_joint_measurements_hold_the_estimate(tmp_path):
    m, ts = _run(tmp_path, "+scenario.faults.joint_dropout=[[11.0,12.0]]")
    assert m["measurement_holds"] == 2 and ts["held"].sum() == 2
    _has_event(m, tmp_path, "holding the model's estimate")


def test_obstacle_dropout_coasts(tmp_path):
    m, ts = _run(tmp_path, "+scenario.faults.obstacle_dropout=[[11.0,12.5]]")
    _has_event(m, tmp_path, "forecasters coasting")
    assert np.isfinite(ts["object_forecast_error"]).all()
    assert ts["object_forecast_error"].max() < 0.1  # the coasted forecast stays close to the sphere


def test_obstacle_appearing_mid_run(tmp_path):
    m, ts = _run(tmp_path, "+scenario.spheres.sphere.appear_at=11.0")
    _has_event(m, tmp_path, "sphere appeared")
    assert m["collisions"] == 0


def test_motor_losing_half_its_gain(tmp_path):
    m, _ = _run(tmp_path, "+scenario.faults.motor_gain_loss={time:10.5,joint:2,factor:0.5}")
    _has_event(m, tmp_path, "motor 2 gain scaled by 0.5")
    assert m["collisions"] == 0


def test_injected_solver_failure_falls_back(tmp_path):
    m, ts = _run(tmp_path, "+scenario.faults.solver_fault_at=[11.0,12.0]")
    assert m["solver_fallbacks"] == 2 and ts["fallback"].sum() == 2
    _has_event(m, tmp_path, "shifted previous plan")


def test_huge_identification_error_is_not_learned(tmp_path):
    m, ts = _run(tmp_path, "+scenario.faults.joint_spike={time:12.0,joint:3,value:1000.0}")
    assert m["adaptation_skipped_rows"] >= 1
    _has_event(m, tmp_path, "adaptation skipped")
    _has_event(m, tmp_path, "measurement rejected")
    assert np.isfinite(ts["theta_pred_next"]).all()


def test_same_config_and_seed_give_identical_metrics(tmp_path):
    def strip(m):
        return {k: v for k, v in m.items() if k not in ("wall_time_s", "time_share", "solve_time_ms", "run_dir",
                                                        "object_fit_time_ms_median")}

    a, ta = _run(tmp_path / "a", "+scenario.faults.joint_noise_std=0.001")
    b, tb = _run(tmp_path / "b", "+scenario.faults.joint_noise_std=0.001")
    assert json.dumps(strip(a), sort_keys=True) == json.dumps(strip(b), sort_keys=True)
    for key in ("theta", "u", "ee"):
        assert np.array_equal(ta[key], tb[key])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_leaves_a_valid_recording_and_partial_metrics(tmp_path, sig):
    exe = Path(sys.executable).parent / "nnmpc-run"
    proc = subprocess.Popen([str(exe), "scenario=rectangle_static", f"run_dir={tmp_path}", "progress=false",
                             f"hydra.run.dir={tmp_path}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (tmp_path / "run.rrd").exists():
        time.sleep(0.2)
    time.sleep(3.0)  # well inside the 110 s scenario
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is False and "KeyboardInterrupt" in m["error"]
    ts = np.load(tmp_path / "timeseries.npz")
    n = len(ts["t"])
    assert 0 < n < 220 and m["samples"] == n and len(ts["u"]) == n
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(tmp_path / "run.rrd")],
                            capture_output=True, text=True, env={**os.environ})
    assert verify.returncode == 0, verify.stderr
