"""Loading run directories for the report, and naming what differs between them.

A **run directory** (``nnmpc-run``) holds ``timeseries.npz`` (one row per sample, see
``History`` in the closed loop), ``config.yaml`` (the resolved config) and ``metrics.json``.

A **campaign directory** holds the same three files for B robots run together; the expected
format (what :func:`load_run` recognises as a campaign, and what :mod:`nnmpc.report.campaign` reads):

- ``metrics.json``: ``{"job": "campaign", "robots": [m_0, …, m_{B−1}], "aggregate": {…},
  "counts": {…}, "campaign": {…}, …}`` with each ``m_b`` a single run's metrics plus ``robot``
  (its number in the campaign) and ``draw`` (the values drawn for it) (``tracking_rmse_m``,
  ``min_clearance_m``, ``capture_time_s`` when the scenario has a target, …; null where
  undefined); ``aggregate``: per metric ``{mean, std, median, p05, p95, worst, ci95, n,
  undefined}``; ``counts``: robots that ``collided``, ``fell_back``, were ``not_caught``
  (written by :mod:`nnmpc.sim.closed_loop`, merged from shards by :mod:`nnmpc.aggregate`);
- ``timeseries.npz``: ``t`` (N,) s shared by all robots, every other series with a leading robot
  dimension, ``(B, N, …)`` (e.g. ``tracking_error`` (B, N), ``clearance`` (B, N));
- ``config.yaml`` as for a single run (its scenario may hold distributions, :mod:`nnmpc.scenarios.families`:
  the report draws the campaign's first robot for the scene).

Errors in the inputs are :class:`ReportInputError`: they name the file and say why.
"""

from __future__ import annotations

import json
import logging
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nnmpc.viz.labels import JointLabels

log = logging.getLogger(__name__)

#: The paper's scenarios (docs/model.md#scenarios) by scenario name.
PAPER_SCENARIOS = {"reach": "S0", "rectangle_static": "S1", "rectangle_dynamic": "S2", "moving_target": "S3",
                   "mass_change": "S4"}
#: Config keys that never describe an experiment (paths, display, threads).
IGNORED_KEYS = ("run_dir", "overwrite", "progress", "debug", "snapshot_every", "snapshot_seconds", "torch_threads",
                "logger.", "hydra.")
#: Per-group keys that name the choice made in a group (shown as ``group=value``).
CHOICE_KEYS = ("name", "kind", "_target_")


class ReportInputError(ValueError):
    """A run directory's file is missing or unreadable; the message names the file and why."""


@dataclass
class RunData:
    """One run (or campaign) directory as the report sees it.

    ts: the time series (``timeseries.npz``), t (N,) s first. cfg: the resolved config as plain
    containers ({} without ``config.yaml``). metrics: ``metrics.json`` ({} without it).
    scenario: the instantiated :class:`~nnmpc.scenarios.Scenario` (None without a config).
    robot: the instantiated arm (None if the config cannot build it). labels: series labels.
    label: the legend entry of this run among others (set by :func:`label_runs`).
    """

    path: Path
    ts: dict[str, np.ndarray]
    cfg: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    scenario: Any = None
    robot: Any = None
    labels: JointLabels = field(default_factory=lambda: JointLabels(0))
    label: str = ""

    @property
    def t(self) -> np.ndarray:
        return self.ts["t"]

    @property
    def is_campaign(self) -> bool:
        return isinstance(self.metrics.get("robots"), list) or self.metrics.get("job") == "campaign"

    @property
    def scenario_name(self) -> str:
        return str(self.cfg.get("scenario", {}).get("name", self.metrics.get("scenario", "?")))

    @property
    def scenario_title(self) -> str:
        """``S2 rectangle_dynamic`` (the paper's label where there is one)."""
        name = self.scenario_name
        return f"{PAPER_SCENARIOS[name]} {name}" if name in PAPER_SCENARIOS else name

    def has(self, key: str) -> bool:
        """The series exists and holds at least one finite value."""
        return key in self.ts and self.ts[key].size > 0 and bool(np.isfinite(self.ts[key]).any())

    def setting(self, dotted: str, default: Any = None) -> Any:
        node: Any = self.cfg
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                return default
            node = node[part]
        return node


def _load_timeseries(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise ReportInputError(f"{path}: not found (is {path.parent} a finished nnmpc-run directory?)")
    try:
        with np.load(path, allow_pickle=False) as z:
            ts = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ReportInputError(f"{path}: not a readable timeseries archive ({type(exc).__name__}: {exc})") from exc
    if "t" not in ts or ts["t"].ndim != 1:
        raise ReportInputError(f"{path}: has no 1-D time axis 't' (keys: {sorted(ts)})")
    n = len(ts["t"])
    for k, v in ts.items():
        if v.ndim == 0 or (v.shape[0] != n and (v.ndim < 2 or v.shape[1] != n)):
            raise ReportInputError(f"{path}: series {k!r} has shape {v.shape}, not (N={n}, ...) or (B, N={n}, ...)")
    return ts


def _load_config(path: Path) -> dict[str, Any]:
    if not path.is_file():
        log.info("%s: not found; figures without scenario geometry or settings", path)
        return {}
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except (OmegaConfBaseException, ValueError, OSError) as exc:  # yaml errors derive from ValueError
        raise ReportInputError(f"{path}: not a readable config ({type(exc).__name__}: {exc})") from exc
    except Exception as exc:  # PyYAML's scanner/parser errors
        if type(exc).__module__.startswith("yaml"):
            raise ReportInputError(f"{path}: not valid YAML ({exc})") from exc
        raise
    if not isinstance(cfg, dict):
        raise ReportInputError(f"{path}: expected a mapping of config groups, got {type(cfg).__name__}")
    return cfg  # type: ignore[return-value]


def _load_metrics(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ReportInputError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(m, dict):
        raise ReportInputError(f"{path}: expected a JSON object, got {type(m).__name__}")
    return m


def _build(cfg: dict[str, Any], key: str, path: Path):
    """Instantiate ``cfg[key]`` (scenario, robot); a config this version cannot build is noted and
    gives None (the figures that need it are skipped), a scenario with bad values is an error."""
    if key not in cfg:
        return None
    from hydra.utils import instantiate

    from nnmpc.scenarios import families
    from nnmpc.scenarios.scenario import ScenarioConfigError

    node = cfg[key]
    if key == "scenario" and families.has_distributions(node):  # a family: its first robot's draw
        camp = cfg.get("campaign") or {}
        shard, shards, robots = int(camp.get("shard", 0)), int(camp.get("shards", 1)), int(camp.get("robots", 1))
        seed = node.get("seed", cfg.get("seed", 0))
        try:
            node, _ = families.draw(node, int(seed or 0), shard * robots // max(shards, 1))
        except (ValueError, TypeError) as exc:
            raise ReportInputError(f"{path}: {exc}") from exc
    try:
        return instantiate(node)
    except ScenarioConfigError as exc:
        raise ReportInputError(f"{path}: {exc}") from exc
    except Exception as exc:  # an older or newer config than this code: report what we can
        log.info("%s: cannot build its %s here (%s: %s); figures that need it are skipped",
                 path, key, type(exc).__name__, exc)
        return None


def load_run(run_dir: str | Path) -> RunData:
    """Read a run or campaign directory (see the module docstring for the files)."""
    path = Path(run_dir)
    if not path.is_dir():
        raise ReportInputError(f"{path}: not a directory")
    ts = _load_timeseries(path / "timeseries.npz")
    cfg = _load_config(path / "config.yaml")
    metrics = _load_metrics(path / "metrics.json")
    run = RunData(path, ts, cfg, metrics)
    run.scenario = _build(cfg, "scenario", path / "config.yaml")
    run.robot = _build(cfg, "robot", path / "config.yaml")
    if run.robot is not None:
        run.labels = JointLabels.of_robot(run.robot)
    else:
        n = ts["theta"].shape[-1] if "theta" in ts else 0
        run.labels = JointLabels(n, "voltage" if "voltage" in ts else "input")
    return run


# --- what differs --------------------------------------------------------------------------------
def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts → {``a.b.c``: leaf}; lists and distributions (a scenario family's
    ``{uniform: [lo, hi]}``) stay leaves (compared whole)."""
    from nnmpc.scenarios.families import is_distribution

    if not isinstance(cfg, dict) or is_distribution(cfg):
        return {prefix: cfg}
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(flatten(v, key) if isinstance(v, dict) and not is_distribution(v) else {key: v})
    return out


def _ignored(key: str) -> bool:
    return any(key == p or key.startswith(p) for p in IGNORED_KEYS)


def _fmt(v: Any) -> str:
    from nnmpc.scenarios.families import is_distribution

    if is_distribution(v):  # U[lo, hi], N(mean, std)
        name, (a, b) = next(iter(v.items()))
        return f"U[{_fmt(a)}, {_fmt(b)}]" if name == "uniform" else f"N({_fmt(a)}, {_fmt(b)})"
    if isinstance(v, list) and any(is_distribution(x) for x in v):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}" if math.isfinite(v) else str(v)
    if isinstance(v, str) and "." in v and v.count(".") > 1:  # a _target_: its last component
        return v.rsplit(".", 1)[-1]
    return str(v)


def differences(flat: list[dict[str, Any]], keys: set[str] | None = None) -> list[list[str]]:
    """For flattened configs, per config the ``key=value`` items of the keys whose values are not
    all equal. A group whose choice key (``adaptation.name``, ``model.kind``) differs is shown
    as ``group=choice`` alone; ignored keys (paths, display) are left out."""
    all_keys = sorted(set().union(*flat)) if keys is None else sorted(keys)
    missing = object()
    diff = [k for k in all_keys if not _ignored(k) and len({repr(f.get(k, missing)) for f in flat}) > 1]
    choice_groups = {k.rsplit(".", 1)[0] for k in diff if "." in k and k.rsplit(".", 1)[1] in CHOICE_KEYS}
    choice_key = {g: next(k for k in CHOICE_KEYS if any(f"{g}.{k}" in f for f in flat)) for g in choice_groups}
    out: list[list[str]] = []
    for f in flat:
        items = []
        for k in diff:
            group, _, leaf = k.rpartition(".")
            if group in choice_groups:
                if leaf == choice_key[group]:
                    value = f.get(k, "–")
                    items.append(f"{group}={group_option(group, value) if leaf == '_target_' else _fmt(value)}")
                continue
            items.append(f"{k}={_fmt(f.get(k, '–'))}")
        out.append(items)
    return out


def group_option(group: str, target: Any) -> str:
    """The ``conf/<group>/`` file whose ``_target_`` is ``target`` (``adaptation`` and
    ``nnmpc.adaptation.FrozenOptimizer`` give ``none``), else the target's class name."""
    from nnmpc.runner import CONF_DIR

    for path in sorted((Path(CONF_DIR) / group.split(".")[-1]).glob("*.yaml")):
        if f"_target_: {target}\n" in path.read_text():
            return path.stem
    return _fmt(target)
