"""The open loop (``job=open_loop``): the plant alone under an input profile, recorded.

The time series (``timeseries.npz``: t, theta, theta_dot, u per sample) are written before the
recording is closed; a failing close is reported as ``recording_error`` in the metrics.
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.io import write_json_atomic
from nnmpc.robot import Plant, check_actuators
from nnmpc.scenarios.profiles import build_profile
from nnmpc.sim.closed_loop import deferred_signals, resolve_path
from nnmpc.sim.history import History
from nnmpc.sim.world import plant_options

__all__ = ["run_open_loop"]


def run_open_loop(cfg: DictConfig, run_dir: Path, robot: Any | None = None) -> dict[str, Any]:
    """Simulate the plant under ``cfg.profile`` for ``cfg.duration`` s; log every sample; return the
    metrics (``robot`` may be given already built)."""
    robot = instantiate(cfg.robot) if robot is None else robot
    report = check_actuators(robot)
    profile = build_profile(OmegaConf.to_container(cfg.profile, resolve=True), robot)
    plant = Plant(robot, sample_time=cfg.sample_time, substeps=cfg.plant.substeps,
                  theta0=torch.tensor(list(cfg.plant.theta0), dtype=torch.float64),
                  backend=str(cfg.plant.get("backend", "auto")), joint_stops=cfg.plant.get("joint_stops", True),
                  backend_options=plant_options(cfg.plant, int(cfg.seed), [0]))
    n_samples = int(math.floor(cfg.duration / cfg.sample_time + 1e-9))
    logger = instantiate(cfg.logger, path=resolve_path(cfg.logger.get("path"), run_dir))
    hist = History()
    step_times: list[float] = []
    interrupted: BaseException | None = None
    kin = robot.kinematics
    try:
        for k in range(n_samples + 1):
            t = k * plant.sample_time
            logger.set_step(k, t)
            with torch.no_grad():
                frames = kin.frames(plant.theta)
                logger.log_robot(kin.capsule_segments(plant.theta, frames)[0], kin.capsule_radii, frames.ee[0])
            logger.log_scalars("joints", {"theta": plant.theta[0], "theta_dot": plant.theta_dot[0]})
            if k == n_samples:
                break
            u = torch.as_tensor(profile(t), dtype=torch.float64)[None]
            logger.log_scalars(robot.input_name, {"commanded": u[0]})
            theta, theta_dot = plant.theta[0].clone(), plant.theta_dot[0].clone()
            t0 = time.perf_counter()
            plant.step(u)
            step_times.append(time.perf_counter() - t0)
            hist.add(t=t, theta=theta, theta_dot=theta_dot, u=u[0])
    except BaseException as exc:  # KeyboardInterrupt/SIGTERM included: keep what was done
        interrupted = exc
    done = len(hist)
    th = np.concatenate([hist.arrays()["theta"], plant.theta.numpy()]) if done else plant.theta.numpy()
    metrics: dict[str, Any] = {
        "job": "open_loop",
        "complete": interrupted is None,
        "samples_planned": n_samples,
        "samples": done,
        "sim_time_s": done * plant.sample_time,
        "final_theta_rad": th[-1].tolist(),
        "max_abs_joint_speed_rad_s": ((np.abs(np.diff(th, axis=0)).max(0) / plant.sample_time).tolist()
                                      if done else None),
        "input_clip_count": plant.clip_count[0].tolist(),
        "joint_limit_hits": plant.stop_count[0].tolist(),
        "final_energy_J": float(plant.energy()[0]),
        "plant_period_ms_median": 1e3 * float(np.median(step_times)) if step_times else None,
        "plant_backend": plant.backend_name,
        "actuators_ok": report.ok,
        "actuator_warnings": report.messages(),
    }
    with deferred_signals():
        if done:
            hist.save(run_dir / "timeseries.npz")
        if interrupted is not None:
            metrics["error"] = repr(interrupted)
            write_json_atomic(run_dir / "metrics.json", metrics)
        try:
            logger.close()
        except Exception as exc:
            metrics["recording_error"] = f"{type(exc).__name__}: {exc}"
            with contextlib.suppress(OSError):
                write_json_atomic(run_dir / "metrics.json", metrics)
    if interrupted is not None:
        raise interrupted
    return metrics
