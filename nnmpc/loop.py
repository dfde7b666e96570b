"""The closed loop: plant and scenario (the world) against the controller, with metrics and logs.

Per sample k (issue 5): measure the plant → the controller adapts, forecasts and solves →
apply the first voltage → log. The world side computes the true metrics of SPEC §10 (true
clearance at every RK4 node, tracking error, capture time, ...) from the plant's state, which
the controller never sees.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from nnmpc.controller import FAR_AWAY, ControlStep, Measurement, NeuroPredictiveController
from nnmpc.geometry import link_obstacle_distances
from nnmpc.io import atomic_write_bytes, write_json_atomic
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.oracle import OraclePredictor
from nnmpc.predictors.checkpoint import default_checkpoint_path, load_checkpoint
from nnmpc.robot import Plant, SerialChainKinematics, check_actuators, load_description
from nnmpc.robot.motors import ActuatedArm
from nnmpc.scenarios import Scenario
from nnmpc.viz.scene import log_sample, log_static_scene, true_link_distances

log = logging.getLogger(__name__)


def build_learned_model(robot: ActuatedArm, sample_time: float, plant: Plant | None = None,
                        checkpoint: str | None = None, target: str | None = None, n_instances: int = 1,
                        kind: str = "learned", dtype: torch.dtype = torch.float64):
    """The pretrained joint predictor (``model=learned``): the packaged checkpoint unless one is
    named, checked against the robot's description and the sample time (the plant is not used)."""
    path = Path(checkpoint) if checkpoint else default_checkpoint_path()
    model, _ = load_checkpoint(path, robot, sample_time, n_instances=n_instances, dtype=dtype, target=target)
    return model


def build_oracle_model(robot: ActuatedArm, sample_time: float, plant: Plant | None = None, substeps: int = 2,
                       kind: str = "oracle") -> OraclePredictor:
    """``model=oracle``: the true dynamics, reading the plant's true state and parameters."""
    return OraclePredictor(robot, sample_time=sample_time, substeps=substeps).attach(plant)


@dataclass
class History:
    """Per-sample time series of a run (saved as ``timeseries.npz``).

    Rows are packed into contiguous blocks every ``block`` samples, so a long run costs its raw
    float64 data and not one small array object per value."""

    rows: dict[str, list] = field(default_factory=dict)
    blocks: dict[str, list] = field(default_factory=dict)
    block: int = 500

    def add(self, **values: Any) -> None:
        for k, v in values.items():
            if hasattr(v, "detach"):
                v = v.detach().cpu().numpy()
            row = self.rows.setdefault(k, [])
            row.append(np.array(v, dtype=np.float64))
            if len(row) >= self.block:
                self.blocks.setdefault(k, []).append(np.stack(row))
                row.clear()

    def __len__(self) -> int:
        return min((self.count(k) for k in self.rows), default=0)

    def count(self, key: str) -> int:
        return sum(len(b) for b in self.blocks.get(key, [])) + len(self.rows.get(key, []))

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for k, row in self.rows.items():
            parts = list(self.blocks.get(k, []))
            if row:
                parts.append(np.stack(row))
            out[k] = np.concatenate(parts)
        return out

    def save(self, path: Path) -> None:
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, **self.arrays())  # type: ignore[arg-type]
        atomic_write_bytes(path, buf.getvalue())


class World:
    """The plant and the scenario: produces measurements and the true metrics."""

    def __init__(self, robot: ActuatedArm, scenario: Scenario, sample_time: float, substeps: int,
                 compile_plant: bool = False):
        self.robot = robot
        self.scenario = scenario
        self.plant = Plant(robot, sample_time=sample_time, substeps=substeps,
                           theta0=torch.tensor(list(scenario.theta0), dtype=torch.float64), compile=compile_plant)
        self.kin = robot.kinematics
        bc, bh = scenario.box_arrays()
        self.box_c = torch.as_tensor(bc)[None] if len(bc) else None
        self.box_h = torch.as_tensor(bh) if len(bh) else None
        self.radii = torch.as_tensor(scenario.sphere_radii()) if scenario.sphere_list else None
        self.mass_applied = False
        self.gain_applied = False
        self._appeared = [s.appear_at <= 0.0 for s in scenario.sphere_list]
        self._dropout = False

    @property
    def t(self) -> float:
        return self.plant.time

    def apply_events(self) -> list[str]:
        """Robot changes due at the current time (mass change, motor gain loss)."""
        events = []
        sc = self.scenario
        if sc.mass_event is not None and not self.mass_applied and self.t >= sc.mass_event.time - 1e-9:
            j = sc.mass_event.link
            new = float(self.plant.link_masses[0, j - 1]) + sc.mass_event.delta
            self.plant.set_link_mass(j, new)
            self.mass_applied = True
            events.append(f"link {j} mass changed to {new:.3f} kg")
        gl = sc.fault.motor_gain_loss
        if gl is not None and not self.gain_applied and self.t >= float(gl["time"]) - 1e-9:
            self.plant.set_motor_gain(int(gl["joint"]), float(gl.get("factor", 0.5)))
            self.gain_applied = True
            events.append(f"motor {int(gl['joint'])} gain scaled by {float(gl.get('factor', 0.5))}")
        for i, sph in enumerate(sc.sphere_list):
            if not self._appeared[i] and self.t >= sph.appear_at - 1e-9:
                self._appeared[i] = True
                events.append(f"obstacle {sph.name} appeared")
        dropout = any(a <= self.t < b for a, b in sc.fault.obstacle_dropout)
        if dropout != self._dropout:
            self._dropout = dropout
            events.append("obstacle measurements lost: forecasters coasting" if dropout
                          else "obstacle measurements back")
        return events

    def measure(self) -> Measurement:
        sc = self.scenario
        theta = torch.as_tensor(sc.measure_joints(self.plant.theta.numpy(), self.t))
        objects = torch.as_tensor(sc.measure_objects(self.t))[None] if sc.n_objects else None
        return Measurement(self.t, theta, objects)

    def true_clearance(self, thetas: torch.Tensor, times: np.ndarray) -> float:
        """Smallest surface distance between the plant's links and the obstacles over the
        configurations thetas (P, n) at times (P,) s; +inf with no obstacles."""
        if self.box_c is None and self.radii is None:
            return math.inf
        with torch.no_grad():
            seg = self.kin.capsule_segments(thetas)
            centers = None
            if self.radii is not None:
                c = np.stack([self.scenario.sphere_positions(float(t)) for t in times])
                centers = torch.as_tensor(np.nan_to_num(c, nan=FAR_AWAY))
            box_c = None if self.box_c is None else self.box_c.expand(len(times), -1, -1)
            d = link_obstacle_distances(seg, self.kin.capsule_radius, centers, self.radii, box_c, self.box_h)
        return float(d.min())

    def step(self, voltage: torch.Tensor) -> float:
        """Apply a voltage for one period; returns the true clearance over its RK4 nodes."""
        t_start = self.t
        self.plant.step(voltage)
        nodes = self.plant.substep_theta[0]
        times = t_start + np.linspace(0.0, self.plant.sample_time, nodes.shape[0])
        return self.true_clearance(nodes, times)


def build_controller(cfg: DictConfig, robot: ActuatedArm, scenario: Scenario, plant: Plant):
    """The controller for ``cfg``; ``plant`` is only handed to the oracle model (an ablation)."""
    T = float(cfg.sample_time)
    desc = load_description(cfg.robot.urdf, cfg.robot.get("ee_link"))
    kin = SerialChainKinematics(desc, float(cfg.robot.link_radius))
    model = instantiate(cfg.model)(robot=robot, sample_time=T, plant=plant)
    params = list(getattr(model, "output_parameters", lambda: [])())
    adaptation = instantiate(cfg.adaptation)(params=params) if params else None
    object_predictor = instantiate(cfg.object_predictor) if scenario.n_objects else None
    lim = torch.maximum(desc.upper.abs(), desc.lower.abs())
    cost = instantiate(cfg.cost, sample_time=T, n_joints=desc.n_joints,
                       joint_limit_deg=float(torch.rad2deg(lim).min()))
    objective = MPCObjective(model, kin, cost, int(cfg.mpc.horizon), int(cfg.mpc.control_horizon))
    solver = instantiate(cfg.solver)(objective, v_max=robot.v_max)
    target_index = scenario.n_objects - 1 if scenario.target_is_moving_object else None
    reference = None if scenario.target_is_moving_object else scenario.reference_at
    bc, bh = scenario.box_arrays()
    ctrl = cfg.get("controller") or {}
    return NeuroPredictiveController(kin, model, objective, solver, adaptation, object_predictor, reference,
                                     target_index, bc, bh, scenario.sphere_radii(), T, robot.v_max,
                                     disturbance=str(ctrl.get("disturbance", "none")),
                                     disturbance_weights=str(ctrl.get("disturbance_weights", "prior")),
                                     disturbance_filter=float(ctrl.get("disturbance_filter", 0.0)),
                                     disturbance_noise_scale=_opt_float(ctrl.get("disturbance_noise_scale")),
                                     disturbance_window=int(ctrl.get("disturbance_window", 16)))


def _opt_float(x) -> float | None:
    return None if x is None else float(x)


def _capture_time(t: np.ndarray, dp: np.ndarray, radius: float, hold: float, T: float) -> float:
    """Start of the first window of ``hold`` s with D_P < radius at every sample; NaN if none."""
    need = int(round(hold / T)) + 1
    run = 0
    for i, ok in enumerate(dp < radius):
        run = run + 1 if ok else 0
        if run >= need:
            return float(t[i - need + 1])
    return math.nan


def run_closed_loop(cfg: DictConfig, run_dir: Path, progress: bool = True,
                    on_sample: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``cfg`` (job=closed_loop) and return the metrics of SPEC §10.

    ``on_sample(k)`` is called after each completed sample (benchmarks, monitoring)."""
    T = float(cfg.sample_time)
    robot = instantiate(cfg.robot)
    scenario: Scenario = instantiate(cfg.scenario)
    report = None
    if scenario.mass_event is not None:
        masses = robot.link_masses.clone()
        masses[scenario.mass_event.link - 1] += scenario.mass_event.delta
        report = check_actuators(robot, masses)
    world = World(copy.deepcopy(robot), scenario, T, int(cfg.plant.substeps), bool(cfg.plant.get("compile", False)))
    controller = build_controller(cfg, robot, scenario, world.plant)
    n_samples = int(math.floor(scenario.duration / T + 1e-9))
    logger = instantiate(cfg.logger, path=_resolve(cfg.logger.get("path"), run_dir))
    hist = History()
    timing = {"solve": 0.0, "plant": 0.0, "adapt": 0.0, "forecast": 0.0, "log": 0.0, "monitor": 0.0}
    events_all: list[tuple[float, str]] = []
    layout = log_static_scene(logger, scenario, world.robot, controller.adaptation)
    kin = world.kin
    wall0 = time.perf_counter()
    bar = _Progress(n_samples, enabled=progress)
    clearance = math.inf
    interrupted: BaseException | None = None
    n_p = controller.horizon
    measured: deque[torch.Tensor] = deque(maxlen=n_p + 2)  # only the last N_P + 2 are needed
    applied: deque[torch.Tensor] = deque(maxlen=n_p + 2)
    try:
        with torch.no_grad():
            clearance = world.true_clearance(world.plant.theta, np.array([0.0]))
        for k in range(n_samples):
            t = world.t
            events = world.apply_events()
            meas = world.measure()
            step: ControlStep = controller.step(meas, inject_solver_fault=scenario.solver_fault(t))
            events += step.events
            timing["solve"] += step.solve.solve_time
            timing["adapt"] += step.adapt_time
            timing["forecast"] += step.forecast_time
            t0 = time.perf_counter()
            theta_before = world.plant.theta[0].clone()
            qd_before = world.plant.theta_dot[0].clone()
            t1 = time.perf_counter()
            clearance_period = world.step(step.voltage)
            t2 = time.perf_counter()
            timing["plant"] += t1 - t0 + (t2 - t1)
            t0 = time.perf_counter()
            with torch.no_grad():
                frames = kin.frames(theta_before[None])
                ee = frames.ee[0]
            ref = torch.as_tensor(scenario.reference_at(t))
            dp = float(torch.linalg.vector_norm(ee - ref))
            timing["monitor"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            hist.add(t=t, theta=theta_before, theta_dot=qd_before, voltage=step.voltage[0], ee=ee, desired=ref,
                     tracking_error=dp, clearance=clearance, clearance_period=clearance_period,
                     solve_time=step.solve.solve_time, iterations=float(step.solve.iterations.float().mean()),
                     cost=float(step.solve.cost.sum()), ete=step.ete, v_star=step.v_star,
                     theta_pred_next=step.prediction_next[0], predicted_theta=step.solve.prediction.theta[0],
                     fallback=float(step.solve.fallback.any()), held=float(step.measurement_held),
                     adapt_skipped=float(step.adapt_skipped), forecast_time=step.forecast_time,
                     link_mass=world.plant.link_masses[0],
                     a_posteriori_error=step.a_posteriori_error[0], error_bound=step.error_bound[0],
                     link_distances=true_link_distances(world, theta_before, t))
            forecast_error = None
            if step.object_forecast is not None:
                fut = t + T * np.arange(1, controller.horizon + 1)
                truth = np.stack([_objects_truth(scenario, float(tt)) for tt in fut])  # (N_P, n_obj, 3)
                err = np.linalg.norm(step.object_forecast[0].numpy() - truth, axis=-1)  # (N_P, n_obj)
                err = np.where(np.isfinite(err), err, -np.inf).max(axis=0)
                forecast_error = np.where(np.isfinite(err), err, np.nan)
                hist.add(object_forecast_error=forecast_error)
            log_sample(logger, layout, k, t, kinematics=kin, scenario=scenario, theta=theta_before,
                       theta_dot=qd_before, ee=ee, desired=ref, tracking_error=dp, clearance=clearance, step=step,
                       link_masses=world.plant.link_masses[0], forecast_error=forecast_error)
            for e in events:
                events_all.append((t, e))
                logger.log_event(f"t={t:.1f}s: {e}")
                log.info("t=%.1f s: %s", t, e)
            timing["log"] += time.perf_counter() - t0
            clearance = clearance_period
            measured.append(theta_before)
            applied.append(step.voltage[0])
            hist.add(horizon_error=_horizon_error(controller.model, measured, applied, n_p))
            bar.update(k + 1, dp, clearance)
            if on_sample is not None:
                on_sample(k)
    except BaseException as exc:  # KeyboardInterrupt/SIGTERM included: keep what was done
        interrupted = exc
        logger.log_event(f"run interrupted: {exc!r}", level="ERROR")
    finally:
        bar.close()
        logger.close()
    wall = time.perf_counter() - wall0
    metrics: dict[str, Any] = {"complete": interrupted is None, "samples_planned": n_samples}
    if hist.rows:
        _trim(hist)
        hist.save(run_dir / "timeseries.npz")
        metrics.update(_metrics(hist.arrays(), scenario, controller, world, T, cfg, wall, timing))
    metrics["events"] = [{"t": t, "event": e} for t, e in events_all]
    metrics["actuator_warnings"] = [] if report is None else report.messages()
    if interrupted is not None:
        metrics["error"] = repr(interrupted)
        write_json_atomic(run_dir / "metrics.json", metrics)
        log.error("run interrupted after %d of %d samples; partial results in %s", len(hist), n_samples, run_dir)
        raise interrupted
    return metrics


def _trim(hist: History) -> None:
    """Cut every series to the samples completed by all of them (an interrupt mid-sample)."""
    n = len(hist)
    for k in hist.rows:
        extra = hist.count(k) - n
        if extra > 0 and len(hist.rows[k]) < extra:  # the extra sample was already packed
            last = hist.blocks[k].pop()
            hist.rows[k][:0] = list(last)
        if extra > 0:
            del hist.rows[k][len(hist.rows[k]) - extra:]


def _horizon_error(model, measured: deque[torch.Tensor], applied: deque[torch.Tensor], n_p: int) -> np.ndarray:
    """|θ(k) − θ̂(k)| (n,) where θ̂(k) is the model's N_P-step prediction from θ(k−N_P), θ(k−N_P−1)
    under the voltages actually applied (learned models; NaN for others or too early)."""
    n = measured[-1].shape[0]
    if not hasattr(model, "one_step_loss") or len(measured) < n_p + 2:
        return np.full(n, np.nan)
    m, a = list(measured), list(applied)  # the last N_P + 2 samples; index k is the newest
    k = len(m) - 1
    kw = {"voltage_prev": a[k - n_p - 1][None]} if getattr(model, "uses_voltage_prev", False) else {}
    with torch.no_grad():
        pred = model.rollout(m[k - n_p][None], m[k - n_p - 1][None], torch.stack(a[k - n_p:k])[None], **kw)
    return (measured[k] - pred[0, -1]).abs().numpy()


def _resolve(path: str | None, run_dir: Path) -> str | None:
    if path is None:
        return None
    return path if Path(path).is_absolute() else str(run_dir / path)


def _objects_truth(scenario: Scenario, t: float) -> np.ndarray:
    pos = scenario.sphere_positions(t)
    if scenario.target_is_moving_object:
        pos = np.vstack([pos, scenario.reference_at(t)[None]])
    return pos


class _Progress:
    """A one-line progress bar on stderr (no dependency), updated a few times per second."""

    def __init__(self, total: int, enabled: bool = True):
        import sys

        self.total, self.enabled, self.out = total, enabled and total > 0, sys.stderr
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, done: int, dp: float, clearance: float) -> None:
        now = time.perf_counter()
        if not self.enabled or (now - self.last < 0.25 and done < self.total):
            return
        self.last = now
        frac = done / self.total
        bar = "#" * int(30 * frac)
        rate = done / max(now - self.t0, 1e-9)
        self.out.write(f"\r[{bar:<30}] {done}/{self.total} samples  {rate:5.1f}/s  "
                       f"D_P {100 * dp:6.2f} cm  clearance {100 * clearance:6.2f} cm")
        self.out.flush()

    def close(self) -> None:
        if self.enabled:
            self.out.write("\n")
            self.out.flush()


def _nanstat(x: np.ndarray, fn) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else math.nan


def _metrics(a: dict[str, np.ndarray], scenario: Scenario, controller, world: World, T: float, cfg: DictConfig,
             wall: float, timing: dict[str, float]) -> dict[str, Any]:
    t = a["t"]
    after = t >= scenario.hold_time
    dp = a["tracking_error"]
    v = a["voltage"]
    vmax = world.robot.v_max
    theta = a["theta"]
    # predictions: one-step error θ(k+1) − θ̂(k+1); N_P-step: the plan's last predicted angle
    meas_next = np.vstack([theta[1:], world.plant.theta.numpy()])
    one_step = meas_next - a["theta_pred_next"]
    n_p = a["predicted_theta"].shape[1]
    np_err = a["horizon_error"]
    lim = float(world.robot.description.upper.min())
    m: dict[str, Any] = {
        "job": "closed_loop",
        "scenario": scenario.name,
        "samples": int(len(t)),
        "tracking_rmse_m": _nanstat(dp[after], lambda x: np.sqrt(np.mean(x**2))),
        "tracking_max_m": _nanstat(dp[after], np.max),
        "min_clearance_m": float(np.min(np.concatenate([a["clearance"], a["clearance_period"]]))),
        "collisions": int(np.sum(a["clearance_period"] < 0)),
        "voltage_saturation_share": float(np.mean(np.abs(v) >= 0.99 * vmax)),
        "plant_clip_count": int(world.plant.clip_count.sum()),
        "joint_velocity_violations": int(np.sum(np.abs(a["theta_dot"]) > math.radians(400.0))),
        "joint_limit_violations": int(np.sum(np.abs(theta) > lim)),
        "solve_time_ms": {"median": 1e3 * _nanstat(a["solve_time"], np.median),
                          "p95": 1e3 * _nanstat(a["solve_time"], lambda x: np.percentile(x, 95)),
                          "max": 1e3 * _nanstat(a["solve_time"], np.max)},
        "solver_iterations_mean": _nanstat(a["iterations"], np.mean),
        "solver_fallbacks": int(a["fallback"].sum()),
        "measurement_holds": int(a["held"].sum()),
        "adaptation_skipped_rows": int(a["adapt_skipped"].sum()),
        "joint_prediction_rmse_rad": {"one_step": np.sqrt(np.nanmean(one_step**2, axis=0)).tolist(),
                                      f"{n_p}_step": np.sqrt(np.nanmean(np_err**2, axis=0)).tolist()
                                      if np.isfinite(np_err).any() else None},
        "ete_final": float(a["ete"][-1]),
        "v_star_median": _nanstat(a["v_star"], np.median),
        "wall_time_s": wall,
        "time_share": {k: v / wall for k, v in timing.items()},
        "settings": {"model": cfg.model.kind, "adaptation": cfg.adaptation.get("name", "?"),
                     "object_predictor": str(cfg.object_predictor.get("_target_", "")).rsplit(".", 1)[-1],
                     "solver": str(cfg.solver.get("_target_", "")).rsplit(".", 1)[-1],
                     "clearance_penalty": bool(cfg.cost.get("clearance", True)),
                     "horizon": int(cfg.mpc.horizon), "control_horizon": int(cfg.mpc.control_horizon),
                     "disturbance": controller.disturbance,
                     "disturbance_weights": controller.disturbance_weights,
                     "disturbance_noise_scale": controller.disturbance_noise_scale},
    }
    if "object_forecast_error" in a:
        err = a["object_forecast_error"]
        m["object_forecast_max_error_m"] = {"median": _nanstat(err, np.median), "max": _nanstat(err, np.max)}
        m["object_fit_time_ms_median"] = 1e3 * _nanstat(a["forecast_time"], np.median)
    if scenario.target_is_moving_object:
        m["capture_time_s"] = _capture_time(t, dp, scenario.capture_radius, scenario.capture_hold, T)
    if scenario.mass_event is not None:
        w = (t >= scenario.mass_event.time) & (t < scenario.mass_event.time + 40.0)
        m["tracking_rmse_after_change_m"] = _nanstat(dp[w], lambda x: np.sqrt(np.mean(x**2)))
    return m
