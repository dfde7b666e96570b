"""The Python API: run an experiment from Python (a script, a notebook) and get its results.

    import nnmpc

    result = nnmpc.run(["experiment=paper_fig6", "scenario.duration=20"])
    result.metrics["tracking_rmse_m"]        # the metrics.json values
    result.timeseries["tracking_error"]      # (samples,) numpy array from timeseries.npz
    result.run_dir                           # outputs/DATE/HH-MM-SS-ffffff_PID

    campaign = nnmpc.run(["experiment=campaign_s2", "campaign.robots=16"])
    campaign.metrics["aggregate"]["tracking_rmse_m"]   # mean, median, p95, worst, ci95 over the robots
    campaign.timeseries["tracking_error"]              # (robots, samples)
    print(campaign.summary())                          # the table nnmpc-run prints

``overrides`` are the command line's (``nnmpc-run`` takes the same); a composed ``DictConfig``
may be passed instead. Each call composes its config afresh (Hydra's compose API), writes to a
new run directory unless ``run_dir`` is given, and can be repeated in one process. Invalid input
raises :class:`nnmpc.errors.UserError` (``ConfigError``, ...) before anything is written.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, open_dict

__all__ = ["RunResult", "compose", "run"]


@dataclass
class RunResult:
    """One run's results.

    Attributes:
        metrics: the run's ``metrics.json`` (tracking RMSE in m, clearance, solve times, ...); a
            campaign's holds ``robots`` (each robot's), ``aggregate`` and ``counts``.
        timeseries: per-sample arrays from ``timeseries.npz`` (``t`` (K,) s, ``theta`` (K, n) rad,
            ``u`` (K, n), ``tracking_error`` (K,) m, ...); a campaign's have a leading robot axis
            (``theta`` (B, K, n)), ``t`` stays (K,).
        run_dir: the run directory, absolute (``config.yaml``, ``run.rrd``, ``metrics.json``,
            ``timeseries.npz``).
        config: the config that ran (resolved).
    """

    metrics: dict[str, Any]
    timeseries: dict[str, Any] = field(repr=False)
    run_dir: Path
    config: DictConfig = field(repr=False)

    def summary(self) -> str:
        """The metrics as ``nnmpc-run`` prints them (a campaign: its aggregate table)."""
        from nnmpc.runner import summary_table

        return summary_table(self.metrics)


def _check_overrides(overrides: object) -> None:
    if isinstance(overrides, (str, bytes)) or not all(isinstance(o, str) for o in overrides):  # type: ignore[attr-defined]
        raise TypeError(f"overrides: a list of strings, e.g. ['scenario=reach'], got {overrides!r}")


def compose(overrides: Sequence[str] = (), config_name: str = "config") -> DictConfig:
    """The config ``nnmpc-run`` would run for these overrides (without Hydra's own node).

    Raises:
        ConfigError: an override that does not compose (unknown group option, key or syntax).
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException

    from nnmpc.cli import conf_dir
    from nnmpc.errors import ConfigError, describe
    from nnmpc.rundir import register_resolvers

    _check_overrides(overrides)
    register_resolvers()
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3", job_name="nnmpc"):
            return hydra_compose(config_name, overrides=list(overrides))
    except HydraException as exc:
        raise ConfigError(describe(exc)) from exc


def run(overrides: Sequence[str] | DictConfig | None = None, *, config_name: str = "config",
        run_dir: str | Path | None = None) -> RunResult:
    """Run one experiment and return its :class:`RunResult`.

    Args:
        overrides: Hydra overrides (``["scenario=reach", "scenario.duration=10"]``), or a config
            from :func:`compose` (or ``hydra.compose``); None: the default experiment.
        config_name: the primary config (``config``).
        run_dir: where to write; default the config's ``run_dir``, else a new
            ``outputs/DATE/HH-MM-SS-ffffff_PID`` under the working directory.

    Raises:
        UserError: invalid config, checkpoint or run directory (nothing is written), or
            ``RecordingError`` after the results were written.
    """
    import numpy as np

    from nnmpc.rundir import default_run_dir, register_resolvers
    from nnmpc.runner import run as run_config
    register_resolvers()
    if not isinstance(overrides, DictConfig):
        _check_overrides(overrides or ())
    if isinstance(overrides, DictConfig):
        cfg = copy.deepcopy(overrides)  # the caller's config stays as it was
    else:
        cfg = compose(list(overrides or ()), config_name)
    target = Path(run_dir) if run_dir is not None else Path(cfg.run_dir) if cfg.get("run_dir") else default_run_dir()
    with open_dict(cfg):
        cfg.run_dir = str(target)
    metrics = run_config(cfg)
    ts_path = target / "timeseries.npz"
    timeseries: dict[str, Any] = {}
    if ts_path.exists():
        with np.load(ts_path) as data:
            timeseries = {k: data[k] for k in data.files}
    return RunResult(metrics, timeseries, target.absolute(), cfg)
