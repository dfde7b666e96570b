"""The keys of a run that no constructor takes: the run's own (``seed``, ``torch_threads``,
``duration``, ``snapshot_*``, ``plant.substeps``, ``plant.theta0``), the campaign's (its size,
shards and device), the recording's buffer sizes, and the learning rate of torch's optimizers
(``adaptation=sgd|adam``). ``sample_time`` and the horizons are :class:`~nnmpc.runspec.RunSpec`'s.
"""

from __future__ import annotations

from typing import Any

import torch
from omegaconf import DictConfig

from nnmpc.params import ANGLES, Rule, bad, gt, int_ge, is_int, rules_of
from nnmpc.robot import Plant
from nnmpc.runspec import RunSpec
from nnmpc.validation.keys import select, value
from nnmpc.validation.resources import max_threads

MAX_SEED = 2**63 - 1
"""The largest seed: torch's and numpy's generators take seeds in [0, 2**63 - 1]."""

SEED = Rule(lambda x: is_int(x) and 0 <= x <= MAX_SEED, f"an integer in 0..{MAX_SEED} (2**63 - 1)")


def threads_rule() -> Rule:
    """``torch_threads``: 1 up to this machine's CPUs (more only oversubscribe them)."""
    n = max_threads()
    return Rule(lambda x: is_int(x) and 1 <= x <= n, f"an integer in 1..{n} (this machine's CPUs)")


RUN_KEYS: dict[str, Rule] = {
    "duration": gt(0, "s"),
    "seed": SEED,
    "plant.substeps": rules_of(Plant)["substeps"],
    "snapshot_every": int_ge(1, "(samples)"),
    "snapshot_seconds": gt(0, "s"),
    "logger.trace_length": int_ge(2),
    "logger.flush_every": int_ge(1),
    "campaign.robots": int_ge(1, "(B, robots run together)"),
    "campaign.record": int_ge(0, "(robots shown in the recording)"),
    "campaign.shards": int_ge(1),
    "campaign.shard": int_ge(0, "(below campaign.shards)"),
    "adaptation.lr": gt(0),
}


def key_problems(cfg: Any, rules: dict[str, Rule], n_joints: int | None = None) -> list[str]:
    """One message per present, non-null key of ``rules`` whose value breaks its rule."""
    errors = []
    for key, rule in rules.items():
        present, v = select(cfg, key)
        allowed = rule.problem(v, {}, n_joints=n_joints) if present else None
        if allowed is not None:
            errors.append(bad(key, v, allowed))
    return errors


def run_key_problems(cfg: DictConfig, n_joints: int | None) -> list[str]:
    """The run's keys: the spec's (``sample_time``, ``mpc.*``), :data:`RUN_KEYS`, the thread
    count, an open loop's start angles, and the campaign's shard and device."""
    spec = RunSpec.config_problems(*(value(cfg, k) for k in ("sample_time", "mpc.horizon", "mpc.control_horizon")))
    rules = {**RUN_KEYS, "torch_threads": threads_rule()}
    if cfg.get("job", "closed_loop") != "closed_loop":
        rules["plant.theta0"] = ANGLES
    return spec + key_problems(cfg, rules, n_joints) + campaign_problems(cfg)


def campaign_problems(cfg: DictConfig) -> list[str]:
    """The campaign's shard inside its shard count and robots, and a device that is there."""
    errors = []
    robots, shard, shards = (value(cfg, f"campaign.{k}") for k in ("robots", "shard", "shards"))
    if is_int(shard) and is_int(shards) and shards >= 1 and not 0 <= shard < shards:
        errors.append(bad("campaign.shard", shard, f"an integer in 0..{shards - 1} (campaign.shards={shards})"))
    if is_int(shards) and is_int(robots) and robots >= 1 and shards > robots:
        errors.append(bad("campaign.shards", shards, f"at most campaign.robots={robots} (each shard runs >= 1 robot)"))
    present, device = select(cfg, "campaign.device")
    if present:
        err = device_error(device)
        if err:
            errors.append(bad("campaign.device", device, err))
    return errors


def device_error(device: Any) -> str | None:
    """Why ``device`` cannot run a campaign here (what is allowed), or None when it can."""
    allowed = "cpu, or cuda / cuda:N where a CUDA device is present"
    if not isinstance(device, str):
        return allowed
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        return allowed
    if dev.type == "cpu":
        return None
    if dev.type != "cuda":
        return allowed
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        return "cpu (no CUDA device here)"
    if dev.index is not None and dev.index >= count:
        return f"cpu, cuda, or cuda:0..cuda:{count - 1} ({count} CUDA device(s) here)"
    return None
