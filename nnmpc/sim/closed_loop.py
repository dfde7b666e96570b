"""The closed loop: the world (plants and scenarios) against the controller, with metrics and logs.

Per sample k (issue 5): apply the scenarios' events → measure → the controller adapts, forecasts
and solves → apply the first input to the plants → record. The world side computes the true
metrics of docs/model.md#metrics (true clearance at every RK4 node, tracking error, capture time, ...) from
the plants' state, which the controller never sees.

B robots run in one batched loop (a campaign, :mod:`nnmpc.sim.campaign`): one batched solve
per sample, every robot with its own plant, scenario draw, adapted weights and disturbance
estimate. A campaign's results hold every robot's metrics and their aggregate (``metrics.json``:
``robots``, ``aggregate``, ``counts``, ``campaign``) and its time series have a robot axis
(``timeseries.npz``: ``t`` (N,), every other series (B, N, ...)); its recording shows the first
``campaign.record`` robots and the aggregate series (:mod:`nnmpc.viz.campaign_recording`).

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
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from nnmpc.io import write_json_atomic
from nnmpc.robot import check_actuators
from nnmpc.robot.arm import ActuatedArm
from nnmpc.scenarios import Scenario
from nnmpc.sim.build import build_controller
from nnmpc.sim.campaign import Campaign, Draw, draw_scenarios
from nnmpc.sim.history import History
from nnmpc.sim.metrics import aggregate, campaign_counts, horizon_error, robot_metrics
from nnmpc.sim.progress import Progress
from nnmpc.sim.world import World, plant_options
from nnmpc.viz.campaign_recording import log_campaign_sample, log_campaign_scene
from nnmpc.viz.scene import log_sample, log_static_scene

__all__ = ["deferred_signals", "resolve_path", "run_closed_loop"]

log = logging.getLogger(__name__)

#: time-series keys shared by all robots (one value per sample); the others have a robot axis
SHARED_KEYS = ("t", "solve_time", "forecast_time")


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


def _robot_arrays(a: dict[str, np.ndarray], b: int) -> dict[str, np.ndarray]:
    return {k: v if k in SHARED_KEYS else v[:, b] for k, v in a.items()}


def _saved_arrays(a: dict[str, np.ndarray], batch: int, campaign: bool) -> dict[str, np.ndarray]:
    """What ``timeseries.npz`` holds: (T, ...) series for a single run; for a campaign ``t`` (T,)
    and every other series (B, T, ...) (a series shared by the batch, such as the solve time, is
    repeated for each robot, so that shards concatenate along the robot axis)."""
    if not campaign:
        return {k: v if k in SHARED_KEYS else v[:, 0] for k, v in a.items()}
    out = {}
    for k, v in a.items():
        if k == "t":
            out[k] = v
        elif k in SHARED_KEYS:
            out[k] = np.broadcast_to(v, (batch, *v.shape)).copy()
        else:
            out[k] = np.moveaxis(v, 1, 0)
    return out


class _RunState:
    """What the loop has done so far, and how it becomes ``metrics.json`` / ``timeseries.npz``."""

    def __init__(self, cfg: DictConfig, world: World, controller: Any, run_dir: Path, n_samples: int,
                 actuator_warnings: list[str], campaign: Campaign, draws: Sequence[Draw]):
        self.cfg, self.world, self.controller, self.run_dir = cfg, world, controller, run_dir
        self.n_samples = n_samples
        self.actuator_warnings = actuator_warnings
        self.campaign = campaign
        self.draws = list(draws)
        self.is_campaign = campaign.is_campaign or world.batch_size > 1
        self.hist = History()
        self.events: list[tuple[float, int, str]] = []
        self.timing = {"solve": 0.0, "plant": 0.0, "adapt": 0.0, "forecast": 0.0, "log": 0.0, "monitor": 0.0}
        self.wall0 = time.perf_counter()
        self.theta_next = world.plant.theta.clone()  # θ after the last completed sample

    def metrics(self, complete: bool) -> dict[str, Any]:
        cfg, world = self.cfg, self.world
        wall = time.perf_counter() - self.wall0
        m: dict[str, Any] = {"job": "campaign" if self.is_campaign else "closed_loop", "complete": complete,
                             "samples_planned": self.n_samples}
        n = len(self.hist)
        a = self.hist.arrays(n) if n else {}
        robot = world.robot
        desc = robot.description
        per_robot = []
        if n:
            final = self.theta_next.numpy()  # what the last sample's one-step prediction is compared with
            for b, (sc, draw) in enumerate(zip(world.scenarios, self.draws, strict=True)):
                rm = robot_metrics(
                    _robot_arrays(a, b), sc, final[b], robot.u_max.numpy(), desc.lower.numpy(), desc.upper.numpy(),
                    desc.velocity_limits.numpy(), int(world.plant.clip_count[b].sum()), float(cfg.sample_time),
                    joint_limit_hits=int(world.plant.stop_count[b].sum()))
                if self.is_campaign:
                    rm = {"robot": draw.robot, **rm, "draw": draw.values}
                elif draw.values:
                    rm["draw"] = draw.values
                per_robot.append(rm)
        if not self.is_campaign:
            if per_robot:
                m.update(per_robot[0])
        else:
            m["campaign"] = self.campaign.describe()
            m["robots"] = per_robot
            m["aggregate"] = aggregate(per_robot)
            m["counts"] = campaign_counts(per_robot)
        m["samples"] = n
        m["wall_time_s"] = wall
        m["time_share"] = {k: v / wall for k, v in self.timing.items()}
        m["settings"] = self.settings()
        numbers = [d.robot for d in self.draws]
        m["events"] = [{"t": t, "robot": numbers[b], "event": e} if self.is_campaign else {"t": t, "event": e}
                       for t, b, e in self.events]
        m["actuator_warnings"] = self.actuator_warnings
        return m

    def settings(self) -> dict[str, Any]:
        cfg = self.cfg

        def target(node: Any) -> str:
            return str(node.get("_target_", "")).rsplit(".", 1)[-1] if node is not None else ""

        return {"model": cfg.model.get("kind", target(cfg.model)), "adaptation": target(cfg.adaptation),
                "object_predictor": target(cfg.object_predictor), "solver": target(cfg.solver),
                "cost_terms": sorted(k for k, v in cfg.cost.terms.items() if v is not None),
                "horizon": int(cfg.mpc.horizon), "control_horizon": int(cfg.mpc.control_horizon),
                "disturbance": self.controller.disturbance.name,
                "robots": self.campaign.robots if self.is_campaign else self.world.batch_size}

    def write(self, complete: bool) -> dict[str, Any]:
        """metrics.json and timeseries.npz, atomically (timeseries only when there are samples)."""
        metrics = self.metrics(complete)
        if len(self.hist):
            self.hist.save(self.run_dir / "timeseries.npz",
                           _saved_arrays(self.hist.arrays(), self.world.batch_size, self.is_campaign))
        write_json_atomic(self.run_dir / "metrics.json", metrics)
        return metrics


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


def run_closed_loop(cfg: DictConfig, run_dir: Path, progress: bool = True,
                    on_sample: Callable[[int], None] | None = None, robot: ActuatedArm | None = None,
                    scenarios: Sequence[Scenario] | None = None) -> dict[str, Any]:
    """Run ``cfg`` (job=closed_loop) and return the metrics of docs/model.md#metrics (also written to
    ``run_dir/metrics.json``, with the time series in ``timeseries.npz``).

    ``robot`` and ``scenarios`` (one per robot: a :class:`~nnmpc.scenarios.Scenario` or a
    robot's :class:`~nnmpc.sim.campaign.Draw`) may be given already built; by default they come
    from ``cfg.robot`` and the draws of ``cfg.scenario`` for the robots of ``cfg.campaign``.
    ``on_sample(k)`` is called after each completed sample (benchmarks, monitoring)."""
    T = float(cfg.sample_time)
    robot = instantiate(cfg.robot) if robot is None else robot
    draws = _draws(cfg, scenarios)
    scenarios = [d.scenario for d in draws]
    campaign = Campaign.of(cfg)
    device = torch.device(campaign.device)
    warnings = _actuator_warnings(robot, draws, campaign.is_campaign or len(draws) > 1)
    plant_drawn: list[dict[str, float]] = []  # the MuJoCo plant's mismatch drawn per robot, reported with its draw
    options = plant_options(cfg.plant, int(cfg.get("seed", 0)), [d.robot for d in draws], plant_drawn)
    if plant_drawn:
        draws = [dataclasses.replace(d, values={**d.values, **v}) for d, v in zip(draws, plant_drawn, strict=True)]
    world = World(copy.deepcopy(robot), scenarios, T, int(cfg.plant.substeps), bool(cfg.plant.get("compile", False)),
                  str(cfg.plant.get("backend", "auto")), device=device,
                  joint_stops=cfg.plant.get("joint_stops", True), plant_options=options)
    controller = build_controller(cfg, robot, scenarios, world.plant, device=device)
    n_samples = int(math.floor(min(s.duration for s in scenarios) / T + 1e-9))
    logger = instantiate(cfg.logger, path=resolve_path(cfg.logger.get("path"), run_dir))
    state = _RunState(cfg, world, controller, run_dir, n_samples, warnings, campaign, draws)
    numbers = [d.robot for d in draws]
    snap_every = int(cfg.get("snapshot_every", 50))
    snap_seconds = float(cfg.get("snapshot_seconds", 10.0))
    last_snap = time.perf_counter()
    snap_cost = 0.0  # wall time of the last snapshot: snapshots take at most ~10 % of the run
    bar = Progress(n_samples, enabled=progress)
    interrupted: BaseException | None = None
    n_p = controller.horizon
    measured: deque[torch.Tensor] = deque(maxlen=n_p + 2)  # only the last N_P + 2 are needed
    applied: deque[torch.Tensor] = deque(maxlen=n_p + 2)
    hist, timing, kin = state.hist, state.timing, world.kin
    scenario = world.scenario
    record = set(range(min(campaign.record, world.batch_size))) if state.is_campaign else {0}
    try:
        if state.is_campaign:
            camp_layout = log_campaign_scene(logger, world.scenarios, world.robot, numbers, campaign.record,
                                             controller.adaptation)
        else:
            layout = log_static_scene(logger, scenario, world.robot, controller.adaptation)
        clearance = world.true_clearance(world.plant.theta[:, None], np.array([0.0]))
        for k in range(n_samples):
            t = world.t
            events = world.apply_events()
            meas = world.measure()
            step = controller.step(meas, inject_solver_fault=world.solver_faults())
            events += step.events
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
                ee = kin.frames(theta).ee
            ref = torch.as_tensor(world.reference_at(t))
            dp = torch.linalg.vector_norm(ee - ref, dim=-1)
            timing["monitor"] += time.perf_counter() - t1
            t0 = time.perf_counter()
            nan = torch.full_like(theta, math.nan)
            hist.add(t=t, theta=theta, theta_dot=theta_dot, u=step.u, ee=ee, desired=ref, tracking_error=dp,
                     clearance=clearance, clearance_period=clearance_period, solve_time=step.solve.solve_time,
                     iterations=step.solve.iterations.view(world.batch_size, -1).float().mean(-1),
                     cost=step.solve.cost, ete=step.ete, v_star=step.v_star, theta_pred_next=step.prediction_next,
                     predicted_theta=step.solve.prediction.theta, fallback=step.solve.fallback.float(),
                     held=step.held.float(), adapt_skipped=step.adapt_skipped.float(),
                     forecast_time=step.forecast_time, link_mass=world.plant.link_masses,
                     a_posteriori_error=nan if step.a_posteriori_error is None else step.a_posteriori_error,
                     error_bound=nan if step.error_bound is None else step.error_bound,
                     link_distances=world.link_distances(theta, t))
            contacts = world.contacts
            if contacts is not None:  # the plant simulates contacts (MuJoCo): the period's, per robot
                hist.add(contact=contacts["obstacle"], contact_force=contacts["force"], self_contact=contacts["self"],
                         contact_point=contacts["point"])
            forecast_error = None
            if step.object_forecast is not None:
                fut = t + T * np.arange(1, n_p + 1)
                truth = world.objects_truth(fut)  # (B, N_P, n_obj, 3)
                err = np.linalg.norm(step.object_forecast.numpy() - truth, axis=-1)  # (B, N_P, n_obj)
                err = np.where(np.isfinite(err), err, -np.inf).max(axis=1)
                forecast_error = np.where(np.isfinite(err), err, np.nan)
                hist.add(object_forecast_error=forecast_error)
            if state.is_campaign:
                log_campaign_sample(logger, camp_layout, k, t, kinematics=kin, scenarios=world.scenarios, theta=theta,
                                    theta_dot=theta_dot, ee=ee, desired=ref.numpy(), tracking_error=dp.numpy(),
                                    clearance=clearance.numpy(), step=step, link_masses=world.plant.link_masses,
                                    forecast_error=forecast_error)
            else:
                log_sample(logger, layout, k, t, kinematics=kin, scenario=scenario, theta=theta[0],
                           theta_dot=theta_dot[0], ee=ee[0], desired=ref[0].numpy(), tracking_error=float(dp[0]),
                           clearance=float(clearance[0]), step=step, link_masses=world.plant.link_masses[0],
                           forecast_error=None if forecast_error is None else forecast_error[0])
            if contacts is not None and not state.is_campaign and hasattr(logger, "log_contacts"):
                logger.log_contacts(contacts["point"][0], float(contacts["force"][0]), bool(contacts["self"][0]))
            for b, e in events:
                state.events.append((t, b, e))
                text = f"robot {numbers[b]}: {e}" if state.is_campaign else e
                if b in record:  # the recording holds the recorded robots' events (its size must not grow with B)
                    logger.log_event(f"t={t:.1f}s: {text}")
                log.info("t=%.1f s: %s", t, text)
            clearance = clearance_period
            measured.append(theta.to(device))
            applied.append(step.u)
            hist.add(horizon_error=horizon_error(controller.model, measured, applied, n_p))
            state.theta_next = world.plant.theta.clone()
            timing["log"] += time.perf_counter() - t0
            if state.is_campaign:
                bar.update(k + 1, f"D_P median {100 * float(dp.median()):6.2f} cm  max {100 * float(dp.max()):6.2f} cm"
                                  f"  clearance min {100 * float(clearance.min()):6.2f} cm")
            else:
                bar.update(k + 1, f"D_P {100 * float(dp[0]):6.2f} cm  clearance {100 * float(clearance[0]):6.2f} cm")
            if on_sample is not None:
                on_sample(k)
            now = time.perf_counter()
            if ((k + 1) % snap_every == 0 or now - last_snap >= snap_seconds) and now - last_snap >= 10 * snap_cost:
                state.write(complete=False)
                logger.flush()
                snap_cost = time.perf_counter() - now
                last_snap = time.perf_counter()
    except BaseException as exc:  # KeyboardInterrupt/SIGTERM included: keep what was done
        interrupted = exc
    finally:
        bar.close()
    with deferred_signals() as received:
        metrics = state.write(complete=interrupted is None)
        if interrupted is not None:
            metrics["error"] = repr(interrupted)
            write_json_atomic(run_dir / "metrics.json", metrics)
            log.error("run interrupted after %d of %d samples; partial results in %s", len(hist), n_samples, run_dir)
            with contextlib.suppress(Exception):
                logger.log_event(f"run interrupted: {interrupted!r}", level="ERROR")
        try:
            logger.close()
        except Exception as exc:
            metrics["recording_error"] = f"{type(exc).__name__}: {exc}"
            write_json_atomic(run_dir / "metrics.json", metrics)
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
