"""The closed loop: the world (plants and scenarios) against the controller, one record per sample.

Per sample k (issue 5): apply the scenarios' events → measure → the controller adapts, forecasts
and solves → apply the first input to the plants → one :class:`~nnmpc.sim.record.SampleRecord`
to every observer. The world side computes the true metrics of docs/model.md#metrics (true
clearance at every RK4 node, tracking error, horizon error, ...) from the plants' state, which the
controller never sees.

B robots run in one batched loop (a campaign, :mod:`nnmpc.sim.campaign`; a single run is a
campaign of one): one batched solve per sample, every robot with its own plant, scenario draw,
adapted weights and disturbance estimate. The loop's own observers (:mod:`nnmpc.sim.observers`)
keep the time series and the metrics, show the progress and take the snapshots; the recording is
one more observer that the runner attaches (:class:`nnmpc.viz.observer.RecordingObserver`).

Nothing is lost: while the run goes on, ``timeseries.npz`` and a partial ``metrics.json``
(``"complete": false``) are refreshed atomically every ``snapshot_every`` samples or
``snapshot_seconds`` of wall time, and the recording is flushed as often; at the end (or on an
interrupt) the metrics and time series are written before the recording is closed, with SIGINT
and SIGTERM held back until the writes are done, and a failure to close the recording is recorded
as ``recording_error`` in the metrics once the results are safe (the runner then reports it).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from nnmpc.controller import NeuroPredictiveController
from nnmpc.robot import check_actuators
from nnmpc.robot.arm import ActuatedArm
from nnmpc.scenarios import Scenario
from nnmpc.sim.build import build_controller
from nnmpc.sim.campaign import Campaign, Draw, draw_scenarios
from nnmpc.sim.metrics import HorizonError
from nnmpc.sim.observers import (
    CallbackObserver,
    HistoryObserver,
    MetricsObserver,
    ProgressObserver,
    SnapshotObserver,
)
from nnmpc.sim.record import Observer, RunInfo, SampleRecord
from nnmpc.sim.world import World, plant_options

__all__ = ["deferred_signals", "resolve_path", "run_closed_loop"]

log = logging.getLogger(__name__)

@contextlib.contextmanager
def deferred_signals() -> Iterator[list[int]]:
    """Hold SIGINT and SIGTERM back inside the block (the signals received are collected in the
    yielded list), so that a second Ctrl-C cannot interrupt the final writes. Only in the main
    thread (elsewhere signals do not reach Python code)."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def hold(signum: int, frame: Any) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _actuator_warnings(robot: ActuatedArm, draws: Sequence[Draw], campaign: bool) -> list[str]:
    """What the actuator check says of each robot's link masses after its mass change (one check
    per distinct change), each message once; in a campaign with the robots it concerns."""
    by_change: dict[tuple[int, float], list[int]] = {}
    for d in draws:
        ev = d.scenario.mass_event
        if ev is not None:
            by_change.setdefault((ev.link, ev.delta), []).append(d.robot)
    robots_of: dict[str, list[int]] = {}
    for (link, delta), robots in by_change.items():
        masses = robot.link_masses.clone()
        masses[link - 1] += delta
        for msg in check_actuators(robot, masses, warn=False).messages():
            robots_of.setdefault(msg, []).extend(robots)
    out = []
    for msg, robots in sorted(robots_of.items()):
        if campaign:
            shown = ", ".join(map(str, sorted(robots)[:8])) + (", ..." if len(robots) > 8 else "")
            msg = f"{msg} ({len(robots)} robot(s): {shown})"
        log.warning("actuator check: %s", msg)
        out.append(msg)
    return out


def _draws(cfg: DictConfig, scenarios: Sequence[Scenario | Draw] | None) -> list[Draw]:
    """Each robot's :class:`Draw`: as given, a bare scenario as its robot's (``Scenario.robot``)
    draw with no drawn values, or by default the campaign's draws from ``cfg``."""
    if scenarios is None:
        return draw_scenarios(cfg)
    return [s if isinstance(s, Draw) else Draw(int(s.robot), s) for s in scenarios]


def _settings(cfg: DictConfig, controller: NeuroPredictiveController, robots: int) -> dict[str, Any]:
    """The run's settings as ``metrics.json`` reports them."""

    def target(node: Any) -> str:
        return str(node.get("_target_", "")).rsplit(".", 1)[-1] if node is not None else ""

    return {"model": cfg.model.get("kind", target(cfg.model)), "adaptation": target(cfg.adaptation),
            "object_predictor": target(cfg.object_predictor), "solver": target(cfg.solver),
            "cost_terms": sorted(k for k, v in cfg.cost.terms.items() if v is not None),
            "horizon": int(cfg.mpc.horizon), "control_horizon": int(cfg.mpc.control_horizon),
            "disturbance": controller.disturbance.name, "robots": robots}


def _build(cfg: DictConfig, run_dir: Path, robot: ActuatedArm | None,
           scenarios: Sequence[Scenario | Draw] | None) -> RunInfo:
    """The world and the controller of the run, and what the observers are told of it."""
    T = float(cfg.sample_time)
    robot = instantiate(cfg.robot) if robot is None else robot
    draws = _draws(cfg, scenarios)
    scenes = [d.scenario for d in draws]
    campaign = Campaign.of(cfg)
    device = torch.device(campaign.device)
    as_campaign = campaign.is_campaign or len(draws) > 1
    warnings = _actuator_warnings(robot, draws, as_campaign)
    plant_drawn: list[dict[str, float]] = []  # the MuJoCo plant's mismatch drawn per robot, reported with its draw
    options = plant_options(cfg.plant, int(cfg.get("seed", 0)), [d.robot for d in draws], plant_drawn)
    if plant_drawn:
        draws = [dataclasses.replace(d, values={**d.values, **v}) for d, v in zip(draws, plant_drawn, strict=True)]
    world = World(copy.deepcopy(robot), scenes, T, int(cfg.plant.substeps), bool(cfg.plant.get("compile", False)),
                  str(cfg.plant.get("backend", "auto")), device=device,
                  joint_stops=cfg.plant.get("joint_stops", True), plant_options=options)
    controller = build_controller(cfg, robot, scenes, world.plant, device=device)
    n_samples = int(math.floor(min(s.duration for s in scenes) / T + 1e-9))
    settings = _settings(cfg, controller, campaign.robots if as_campaign else world.batch_size)
    return RunInfo(world, controller, draws, campaign, as_campaign, n_samples, T, run_dir, settings, warnings,
                   wall0=time.perf_counter())


def _sample(run: RunInfo, k: int, clearance: torch.Tensor, horizon: HorizonError) -> SampleRecord:
    """Sample k: events → measure → the controller's step → the plants over one period; the
    true errors of the world (docs/model.md#metrics)."""
    world, controller, timing = run.world, run.controller, run.timing
    t = world.t
    events = world.apply_events()
    step = controller.step(world.measure(), inject_solver_fault=world.solver_faults())
    timing["solve"] += step.solve.solve_time
    timing["adapt"] += step.adapt_time
    timing["forecast"] += step.forecast_time
    t0 = time.perf_counter()
    theta = world.plant.theta.clone()
    theta_dot = world.plant.theta_dot.clone()
    clearance_period = world.step(step.u)
    t1 = time.perf_counter()
    timing["plant"] += t1 - t0
    with torch.no_grad():
        ee = world.kin.frames(theta).ee
    ref = torch.as_tensor(world.reference_at(t))
    forecast_error = None
    if step.object_forecast is not None:
        fut = t + run.sample_time * np.arange(1, controller.horizon + 1)
        err = np.linalg.norm(step.object_forecast.numpy() - world.objects_truth(fut), axis=-1)  # (B, N_P, n_obj)
        err = np.where(np.isfinite(err), err, -np.inf).max(axis=1)
        forecast_error = np.where(np.isfinite(err), err, np.nan)
    record = SampleRecord(
        k, t, theta, theta_dot, step.u, ee, ref, torch.linalg.vector_norm(ee - ref, dim=-1), clearance,
        clearance_period, world.plant.link_masses, world.link_distances(theta, t), world.contacts, forecast_error,
        horizon(theta, step.u, step.output_offset, step.input_offset), world.plant.theta.clone(), step,
        events + step.events)
    timing["monitor"] += time.perf_counter() - t1
    return record


def _end(chain: Sequence[Observer], results: MetricsObserver, error: BaseException | None) -> dict[str, Any]:
    """End the observers in order up to the results (whose failure to write is the run's), then the
    others, each of which that fails to end is reported in the metrics as ``<name>_error``."""
    i = list(chain).index(results)
    for obs in chain[: i + 1]:
        obs.on_end(error)
    for obs in chain[i + 1:]:
        try:
            obs.on_end(error)
        except Exception as exc:
            results.metrics[f"{obs.name}_error"] = f"{type(exc).__name__}: {exc}"
            results.rewrite()
    return results.metrics


def run_closed_loop(cfg: DictConfig, run_dir: Path, progress: bool = True,
                    on_sample: Callable[[int], None] | None = None, robot: ActuatedArm | None = None,
                    scenarios: Sequence[Scenario] | None = None,
                    observers: Sequence[Observer] = ()) -> dict[str, Any]:
    """Run ``cfg`` (job=closed_loop) and return the metrics of docs/model.md#metrics (also written to
    ``run_dir/metrics.json``, with the time series in ``timeseries.npz``).

    ``robot`` and ``scenarios`` (one per robot: a :class:`~nnmpc.scenarios.Scenario` or a
    robot's :class:`~nnmpc.sim.campaign.Draw`) may be given already built; by default they come
    from ``cfg.robot`` and the draws of ``cfg.scenario`` for the robots of ``cfg.campaign``.
    ``observers`` (:class:`~nnmpc.sim.record.Observer`) see every sample's record after the
    loop's own (progress, history, metrics), e.g. the recording (the runner attaches
    :class:`nnmpc.viz.observer.RecordingObserver`); ``on_sample(k)`` is called after each
    completed sample (benchmarks, monitoring)."""
    run = _build(cfg, run_dir, robot, scenarios)
    history = HistoryObserver()
    results = MetricsObserver(history)
    extra = [*observers, *([CallbackObserver(on_sample)] if on_sample is not None else [])]
    snapshots = SnapshotObserver([results, *observers], int(cfg.get("snapshot_every", 50)),
                                 float(cfg.get("snapshot_seconds", 10.0)))
    chain: list[Observer] = [ProgressObserver(progress), history, results, *extra, snapshots]
    world, timing = run.world, run.timing
    horizon = HorizonError(run.controller.model, run.controller.horizon, torch.device(run.campaign.device))
    for obs in chain:  # what cannot start (a recording that cannot be opened) stops the run before any result
        obs.on_start(run)
    interrupted: BaseException | None = None
    try:
        clearance = world.true_clearance(world.plant.theta[:, None], np.array([0.0]))
        for k in range(run.n_samples):
            record = _sample(run, k, clearance, horizon)
            clearance = record.clearance_period
            t0 = time.perf_counter()
            for obs in chain:
                obs.on_sample(record)
            timing["log"] += time.perf_counter() - t0
    except BaseException as exc:  # KeyboardInterrupt/SIGTERM included: keep what was done
        interrupted = exc
    with deferred_signals() as received:
        metrics = _end(chain, results, interrupted)
    if received:
        log.warning("%d interrupt(s) arrived while the results were written; they are complete", len(received))
    if interrupted is not None:
        raise interrupted
    return metrics


def resolve_path(path: str | None, run_dir: Path) -> str | None:
    """A recording path: absolute as given, relative ones inside ``run_dir``."""
    if path is None:
        return None
    return path if Path(path).is_absolute() else str(run_dir / path)
