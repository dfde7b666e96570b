"""Campaigns: B robots run together, each with its own draw of the scenario (docs/model.md#campaigns).

The ``campaign`` config group (``conf/campaign/``) says how many robots run (``robots``, B), how
many the recording shows (``record``), which part of the campaign this process runs (``shard``
of ``shards``) and where the batched tensors live (``device``). Robot b of a campaign is robot b
whichever shard runs it: its scenario is drawn from (seed, b) (:mod:`nnmpc.scenarios.families`),
so the shards of a campaign together run exactly the robots of the unsharded campaign, and
:mod:`nnmpc.aggregate` merges their directories into one.

:func:`draw_scenarios` draws, checks and builds the scenarios of a shard's robots;
:func:`campaign_summary_table` prints a campaign's aggregate (``metrics.json``'s ``aggregate`` and
``counts``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from hydra.utils import get_object, instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.errors import ConfigError, _is_signature_error, describe, find_user_error, robot_errors
from nnmpc.scenarios import Scenario, families
from nnmpc.scenarios.grid import check_scenario_draw, snap_scenario_times
from nnmpc.sim.metrics import AGGREGATED, HIGHER_IS_BETTER

__all__ = ["Campaign", "Draw", "draw_scenarios", "campaign_summary_table", "shard_range"]

#: robots shown in the recording when ``campaign.record`` is not set
DEFAULT_RECORD = 4


def shard_range(robots: int, shard: int, shards: int) -> range:
    """The robot numbers of shard ``shard`` of ``shards`` of a campaign of ``robots``: contiguous
    blocks of sizes differing by at most one, together 0 … robots − 1."""
    return range(shard * robots // shards, (shard + 1) * robots // shards)


@dataclass(frozen=True)
class Campaign:
    """What the ``campaign`` group says (see the module docstring)."""

    robots: int = 1
    record: int = DEFAULT_RECORD
    shard: int = 0
    shards: int = 1
    device: str = "cpu"

    @classmethod
    def of(cls, cfg: DictConfig) -> Campaign:
        """The campaign of ``cfg`` (a config without a ``campaign`` node: one robot)."""
        node = cfg.get("campaign") or {}
        return cls(int(node.get("robots", 1)), int(node.get("record", DEFAULT_RECORD)), int(node.get("shard", 0)),
                   int(node.get("shards", 1)), str(node.get("device", "cpu")))

    @property
    def indices(self) -> range:
        """The robot numbers this shard runs."""
        return shard_range(self.robots, self.shard, self.shards)

    @property
    def is_campaign(self) -> bool:
        """More than one robot in the campaign (even if this shard runs one): results in the
        campaign format (``metrics.json`` with ``robots``, time series with a robot axis)."""
        return self.robots > 1

    def describe(self) -> dict[str, Any]:
        """The campaign as ``metrics.json`` records it."""
        r = self.indices
        return {"robots": self.robots, "shard": self.shard, "shards": self.shards, "first_robot": r.start,
                "robots_here": len(r), "record": self.record, "device": self.device}


@dataclass
class Draw:
    """One robot's draw: its number in the campaign, its scenario, the values drawn for it (by
    key, ``{"scenario.mass_change.delta": 2.31}``) and the event times moved onto the sample grid
    ((key, drawn, moved to))."""

    robot: int
    scenario: Scenario
    values: dict[str, float] = field(default_factory=dict)
    snapped: list[tuple[str, float, float]] = field(default_factory=list)


def _seed(cfg: DictConfig) -> int:
    node = cfg.get("scenario") or {}
    seed = node.get("seed", cfg.get("seed", 0))
    return int(seed if seed is not None else cfg.get("seed", 0))


def _build(node: dict[str, Any]) -> Scenario:
    """The scenario of a plain drawn config: its ``_target_`` called with the values (Hydra's
    instantiate when some value holds a ``_target_`` of its own)."""
    rest = {k: v for k, v in node.items() if k != "_target_"}
    if "_target_" not in node or "_target_" in repr(rest):
        return instantiate(node)
    try:
        return get_object(node["_target_"])(**rest)
    except TypeError as exc:
        if _is_signature_error(exc):  # an unknown scenario key
            raise ConfigError(f"scenario: {exc}") from None
        raise


def draw_scenarios(cfg: DictConfig, robots: Sequence[int] | None = None, n_joints: int | None = None,
                   check: bool = True) -> list[Draw]:
    """The scenarios of robots ``robots`` (default: this shard's, :attr:`Campaign.indices`), each
    drawn from (seed, robot) (:func:`nnmpc.scenarios.families.draw`), its event times moved onto
    the sample grid, checked like a plain scenario (``check``: :func:`nnmpc.scenarios.grid.check_scenario_draw`)
    and built. Raises one :class:`ConfigError` naming the robots whose draws are invalid."""
    robots = list(Campaign.of(cfg).indices if robots is None else robots)
    seed = _seed(cfg)
    T = float(cfg.sample_time)
    base = families.plain(OmegaConf.to_container(cfg.scenario, resolve=True))  # plain and resolved, once
    drawn_any = families.has_distributions(base)
    draws: list[Draw] = []
    messages: list[tuple[int, str]] = []
    for b in robots:
        node, values = families.draw(base, seed, b)
        snapped = snap_scenario_times(node, T) if drawn_any else []
        errors = check_scenario_draw(node, T, n_joints) if check and drawn_any else []
        if errors:
            messages += [(b, e) for e in errors]
            continue
        node["robot"] = b
        try:
            scenario = _build(node)
        except Exception as exc:
            user = find_user_error(exc)
            if user is None:
                raise
            messages.append((b, describe(user)))
            continue
        draws.append(Draw(b, scenario, values, snapped))
    if messages:
        raise ConfigError("invalid config:\n  " + "\n  ".join(robot_errors(messages, len(robots))))
    return draws


def _fmt(x: Any, scale: float) -> str:
    if not isinstance(x, (int, float)) or not math.isfinite(float(x)):
        return "–"
    return f"{scale * float(x):.4g}"


#: (metric, column label, display scale): the summary table's rows
_ROWS = {"tracking_rmse_m": ("tracking RMSE (cm)", 100.0), "tracking_max_m": ("tracking max (cm)", 100.0),
         "tracking_rmse_after_change_m": ("RMSE after change (cm)", 100.0),
         "min_clearance_m": ("min clearance (cm)", 100.0), "capture_time_s": ("capture time (s)", 1.0)}


def campaign_summary_table(metrics: dict[str, Any]) -> str:
    """A campaign's ``metrics.json`` as a table: one row per aggregated metric (mean ± half the
    95 % interval, median, the bad tail, worst, robots with a value), then the counts."""
    agg = metrics.get("aggregate") or {}
    header = ("metric", "mean ± 95% CI", "median", "p95 / p5", "worst", "n")
    rows = [header]
    for key in AGGREGATED:
        if key not in agg:
            continue
        s = agg[key]
        label, scale = _ROWS.get(key, (key, 1.0))
        lo, hi = (s.get("ci95") or [None, None])[:2]
        mean = _fmt(s.get("mean"), scale)
        if isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and math.isfinite(lo) and math.isfinite(hi):
            mean += f" ± {scale * (hi - lo) / 2:.2g}"
        tail = s.get("p05") if key in HIGHER_IS_BETTER else s.get("p95")
        rows.append((label, mean, _fmt(s.get("median"), scale), _fmt(tail, scale), _fmt(s.get("worst"), scale),
                     f"{s.get('n', 0)}" + (f" (+{s['undefined']} undefined)" if s.get("undefined") else "")))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    counts = metrics.get("counts") or {}
    camp = metrics.get("campaign") or {}
    head = f"campaign: {counts.get('robots', len(metrics.get('robots', [])))} robots"
    if camp.get("shards", 1) > 1:
        head += (f" (shard {camp['shard']} of {camp['shards']}: robots {camp['first_robot']}.."
                 f"{camp['first_robot'] + camp['robots_here'] - 1} of {camp['robots']})")
    tail = ", ".join(f"{counts[k]} {k.replace('_', ' ')}" for k in ("collided", "fell_back", "not_caught")
                     if k in counts)
    return "\n".join([head, *lines, tail])
