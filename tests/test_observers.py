"""The closed loop's records and observers, and the controller's guard seam (issue 21)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.controller import ControllerState, GuardContext, Measurement, StepGuard
from nnmpc.runner import CONF_DIR
from nnmpc.sim.closed_loop import run_closed_loop
from nnmpc.sim.record import Observer, RunInfo, SampleRecord

F64 = torch.float64


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["scenario=reach", "scenario.duration=3", "progress=false",
                                            "logger.enabled=false", *overrides])


class Log(Observer):
    """Everything it is told, in order."""

    name = "log"

    def __init__(self):
        self.calls: list[str] = []
        self.records: list[SampleRecord] = []
        self.run: RunInfo | None = None
        self.error: BaseException | None = None

    def on_start(self, run):
        self.calls.append("start")
        self.run = run

    def on_sample(self, record):
        self.calls.append(f"sample {record.k}")
        self.records.append(record)

    def flush(self):
        self.calls.append("flush")

    def on_end(self, error):
        self.calls.append("end")
        self.error = error


def test_an_observer_sees_every_sample_in_order_and_its_records_are_the_time_series(tmp_path):
    obs = Log()
    m = run_closed_loop(_cfg("snapshot_every=2", "snapshot_seconds=1000"), tmp_path, progress=False,
                        observers=[obs])
    n = m["samples"]
    assert n == 6 and obs.run is not None and obs.run.n_samples == 6 and obs.run.as_campaign is False
    samples = [f"sample {k}" for k in range(n)]
    assert [c for c in obs.calls if c.startswith("sample")] == samples
    assert obs.calls[0] == "start" and obs.calls[-1] == "end" and obs.error is None
    # the snapshots (every 2 samples, or fewer when they cost more than a tenth of the run) flush every observer
    flushed = [obs.calls[i - 1] for i, c in enumerate(obs.calls) if c == "flush"]
    assert 1 <= len(flushed) <= 3 and all(int(c.split()[1]) % 2 == 1 for c in flushed), obs.calls
    ts = np.load(tmp_path / "timeseries.npz")
    assert np.array_equal(ts["tracking_error"], [float(r.tracking_error[0]) for r in obs.records])
    assert np.array_equal(ts["theta"], np.stack([r.theta[0].numpy() for r in obs.records]))
    assert np.array_equal(ts["u"], np.stack([r.u[0].numpy() for r in obs.records]))
    for a, b in zip(obs.records, obs.records[1:], strict=False):  # θ after a period is θ at the next sample
        assert torch.equal(a.theta_next, b.theta) and b.t == pytest.approx(a.t + 0.5)
    r = obs.records[-1]
    assert r.theta.shape == (1, 4) and r.ee.shape == (1, 3) and r.tracking_error.shape == (1,)
    ee_error = torch.linalg.vector_norm(r.ee - r.desired, dim=-1)
    assert torch.equal(r.tracking_error, ee_error)
    assert not (tmp_path / "run.rrd").exists()  # the loop alone records nothing: the runner attaches it


def test_an_observer_that_fails_to_end_is_reported_and_the_results_are_kept(tmp_path):
    class Broken(Observer):
        name = "broken"

        def on_end(self, error):
            raise RuntimeError("disk on fire")

    m = run_closed_loop(_cfg(), tmp_path, progress=False, observers=[Broken()])
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert m["broken_error"] == saved["broken_error"] == "RuntimeError: disk on fire"
    assert saved["complete"] is True and saved["samples"] == 6


def test_an_interrupt_in_an_observer_keeps_the_partial_results_and_ends_every_observer(tmp_path):
    class Stop(Observer):
        def on_sample(self, record):
            if record.k == 2:
                raise KeyboardInterrupt("stop")

    log = Log()
    with pytest.raises(KeyboardInterrupt):
        run_closed_loop(_cfg(), tmp_path, progress=False, observers=[log, Stop()])
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["complete"] is False and saved["samples"] == 3 and "stop" in saved["error"]
    assert isinstance(log.error, KeyboardInterrupt) and log.calls[-1] == "end"


# ---------------------------------------------------------------- the guard seam
def _controller(guard: StepGuard | None, robots: int = 2):
    from hydra.utils import instantiate

    from nnmpc.robot import Plant
    from nnmpc.sim.build import build_controller

    cfg = _cfg("scenario=rectangle_static", "scenario.duration=4")
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario)
    plant = Plant(robot, sample_time=cfg.sample_time, batch_size=robots,
                  theta0=torch.tensor(list(scenario.theta0), dtype=F64))
    ctrl = build_controller(cfg, robot, [scenario] * robots, plant)
    if guard is not None:
        ctrl.guard = guard
    return ctrl, plant


class FreezeRobotOne(StepGuard):
    """Freezes robot 1's adaptation from sample 2 on and logs it; zeroes robot 0's input."""

    def __init__(self):
        self.errors: list[torch.Tensor] = []

    def check(self, ctx: GuardContext) -> None:
        assert isinstance(ctx.state, ControllerState) and ctx.theta.shape == ctx.error.shape == (2, 4)
        self.errors.append(ctx.error.clone())
        if ctx.k == 2:
            ctx.state.frozen = torch.tensor([False, True])
            ctx.events.append((1, "guard: adaptation frozen"))

    def limit(self, ctx, result):
        result.u[0] = 0.0
        return result


def test_a_guard_sees_the_error_freezes_a_robots_adaptation_and_limits_its_input():
    ctrl, plant = _controller(FreezeRobotOne())
    w0 = ctrl.model.w_out.detach().clone()
    guard = ctrl.guard
    assert isinstance(guard, FreezeRobotOne)
    events = []
    for k in range(6):
        w_before = ctrl.model.w_out.detach().clone()
        step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
        events += [(k, b, e) for b, e in step.events]
        assert float(step.u[0].abs().max()) == 0.0 and float(step.u[1].abs().max()) > 0.0
        if k >= 3:  # robot 1 learns no more; robot 0 still does
            assert torch.equal(ctrl.model.w_out[1], w_before[1])
        plant.step(step.u)
    assert (2, 1, "guard: adaptation frozen") in events
    assert any(b == 1 and "frozen by the guard" in e for _, b, e in events)
    assert not any(b == 0 and "frozen" in e for _, b, e in events)
    assert not torch.equal(ctrl.model.w_out[0], w0[0])  # robot 0 adapted
    first = guard.errors[0]
    assert bool(torch.isnan(first).all())  # no prediction yet at sample 0
    assert all(math.isfinite(float(x)) for x in guard.errors[3][0])


def test_the_default_guard_changes_nothing():
    ctrl, plant = _controller(None, robots=1)
    again, plant2 = _controller(StepGuard(), robots=1)
    for _ in range(4):
        a = ctrl.step(Measurement(plant.time, plant.theta.clone()))
        b = again.step(Measurement(plant2.time, plant2.theta.clone()))
        assert torch.equal(a.u, b.u)
        plant.step(a.u)
        plant2.step(b.u)
