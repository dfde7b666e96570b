"""The experiment runner: a pure ``run(cfg) -> metrics`` under a thin ``@hydra.main``.

``nnmpc-run`` (or ``make run``) runs the default experiment and leaves ``run.rrd`` (the Rerun
recording) and ``metrics.json`` in the Hydra run directory under ``outputs/``.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.io import atomic_write_bytes, write_json_atomic
from nnmpc.robot import Plant, check_actuators
from nnmpc.validation import ConfigError, validate_config

log = logging.getLogger(__name__)

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
JOBS = ("closed_loop", "open_loop")


def validate(cfg: DictConfig) -> None:
    """Check every key before anything is built (see :mod:`nnmpc.validation`)."""
    if cfg.get("job") not in JOBS:
        raise ConfigError(f"job={cfg.get('job')!r} is invalid: allowed one of {list(JOBS)}")
    validate_config(cfg)


def _terminate(signum, frame) -> None:
    """SIGTERM ends a run like Ctrl-C does: partial results are written on the way out."""
    raise KeyboardInterrupt(f"signal {signum}")


def resolve_run_dir(cfg: DictConfig) -> Path:
    """The run directory: ``cfg.run_dir``, else Hydra's output directory, else the cwd."""
    if cfg.get("run_dir"):
        return Path(cfg.run_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ValueError, ImportError):
        return Path.cwd()


def _logger(cfg: DictConfig, run_dir: Path):
    path = cfg.logger.get("path")
    if path is not None and not Path(path).is_absolute():
        path = str(run_dir / path)
    return instantiate(cfg.logger, path=path)


def run_open_loop(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Simulate the plant under ``cfg.profile``; log every sample; return the metrics."""
    robot = instantiate(cfg.robot)
    report = check_actuators(robot)
    profile = instantiate(cfg.profile)
    if getattr(profile, "n_joints", robot.n_joints) != robot.n_joints:
        raise ConfigError(f"profile: gives {profile.n_joints} voltages, the robot has {robot.n_joints} joints")
    plant = Plant(robot, sample_time=cfg.sample_time, substeps=cfg.plant.substeps,
                  theta0=torch.tensor(list(cfg.plant.theta0), dtype=torch.float64))
    n_samples = int(math.floor(cfg.duration / cfg.sample_time + 1e-9))
    logger = _logger(cfg, run_dir)
    step_times, thetas, volts = [], [plant.theta[0].numpy().copy()], []
    try:
        kin = robot.kinematics
        for k in range(n_samples + 1):
            t = k * plant.sample_time
            logger.set_step(k, t)
            with torch.no_grad():
                frames = kin.frames(plant.theta)
                logger.log_robot(kin.capsule_segments(plant.theta, frames)[0], kin.capsule_radii, frames.ee[0])
            logger.log_scalars("joints", {"theta": plant.theta[0], "theta_dot": plant.theta_dot[0]})
            if k == n_samples:
                break
            v = torch.as_tensor(profile(t), dtype=torch.float64)[None]
            logger.log_scalars("voltage", {"commanded": v[0]})
            t0 = time.perf_counter()
            plant.step(v)
            step_times.append(time.perf_counter() - t0)
            thetas.append(plant.theta[0].numpy().copy())
            volts.append(v[0].numpy())
    finally:
        logger.close()
    th = np.stack(thetas)
    metrics = {
        "job": "open_loop",
        "samples": n_samples,
        "sim_time_s": n_samples * plant.sample_time,
        "final_theta_rad": th[-1].tolist(),
        "max_abs_joint_speed_rad_s": (np.abs(np.diff(th, axis=0)).max(0) / plant.sample_time).tolist(),
        "voltage_clip_count": plant.clip_count[0].tolist(),
        "final_energy_J": float(plant.energy()[0]),
        "plant_period_ms_median": 1e3 * float(np.median(step_times)),
        "actuators_ok": report.ok,
        "actuator_warnings": report.messages(),
    }
    return metrics


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the experiment ``cfg`` and return its metrics (also written to ``metrics.json``)."""
    validate(cfg)
    torch.set_num_threads(int(cfg.torch_threads))
    torch.manual_seed(int(cfg.seed))
    run_dir = resolve_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(run_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True).encode())
    t0 = time.perf_counter()
    previous = signal.getsignal(signal.SIGTERM)
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        if cfg.job == "open_loop":
            metrics = {"complete": True, **run_open_loop(cfg, run_dir)}
        else:
            from nnmpc.sim.closed_loop import run_closed_loop

            metrics = run_closed_loop(cfg, run_dir, progress=bool(cfg.get("progress", True)))
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    metrics["wall_time_s"] = time.perf_counter() - t0
    metrics["run_dir"] = str(run_dir)
    write_json_atomic(run_dir / "metrics.json", metrics)
    log.info("metrics written to %s", run_dir / "metrics.json")
    return metrics


def summary_table(metrics: dict[str, Any]) -> str:
    """The metrics as an aligned two-column table (nested values flattened with dots)."""
    flat: list[tuple[str, str]] = []

    def walk(prefix: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x)
        elif isinstance(v, float):
            flat.append((prefix, f"{v:.6g}"))
        elif isinstance(v, list) and v and isinstance(v[0], float):
            flat.append((prefix, "[" + ", ".join(f"{x:.4g}" for x in v) + "]"))
        elif not (isinstance(v, list) and v and isinstance(v[0], dict)):
            flat.append((prefix, str(v)))

    walk("", metrics)
    width = max(len(k) for k, _ in flat)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in flat)


def main() -> None:
    """Console script ``nnmpc-run``: Hydra command line around :func:`run`."""
    import hydra

    @hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
    def _main(cfg: DictConfig) -> None:
        metrics = run(cfg)
        print(summary_table(metrics))  # noqa: T201 - the console script's report


    _main()
