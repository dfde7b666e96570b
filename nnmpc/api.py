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

``overrides`` are the command line's (``nnmpc-run`` takes the same), a list of ``key=value``
strings; a composed ``DictConfig`` may be passed instead. A dict is refused (its values would
not be overrides): write ``[f"{k}={v}" for k, v in d.items()]``. Each call composes its config
afresh (Hydra's compose API), writes to a new run directory unless ``run_dir`` is given, and can
be repeated in one process. Calls from several threads are safe: they run one at a time (Hydra's
global state, torch's seed and thread count are the process's). Invalid input raises
:class:`nnmpc.errors.UserError` (``ConfigError``, ...) before anything is written; outputs
that cannot be written raise :class:`nnmpc.errors.OutputError`.
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, open_dict

from nnmpc.errors import UserError

__all__ = ["OverridesError", "RunResult", "compose", "run"]

_LOCK = threading.RLock()
"""Held by :func:`compose` and :func:`run`: Hydra's ``GlobalHydra``, torch's global seed and
thread count allow one run at a time per process."""


class OverridesError(UserError, TypeError):
    """``overrides`` is not a list of ``key=value`` strings."""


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
    allowed = "a list of 'key=value' strings, e.g. ['scenario=reach', 'scenario.duration=10']"
    if isinstance(overrides, Mapping):
        raise OverridesError(f"overrides={dict(overrides)!r} is invalid: a dict's values would be lost; allowed "
                             f"{allowed} (from a dict: [f'{{k}}={{v}}' for k, v in d.items()])")
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Sequence) or not all(
            isinstance(o, str) for o in overrides):
        raise OverridesError(f"overrides={overrides!r} is invalid: allowed {allowed}")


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
        with _LOCK, initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3", job_name="nnmpc"):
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
        UserError: invalid config, overrides, checkpoint or run directory (nothing is written),
            or ``RecordingError`` after the results were written.
        OutputError: the run directory's files could not be written (the message says what
            was kept).
    """
    with _LOCK:
        return _run(overrides, config_name, run_dir)


def _run(overrides: Sequence[str] | DictConfig | None, config_name: str, run_dir: str | Path | None) -> RunResult:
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
