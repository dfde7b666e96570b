"""``nnmpc-aggregate SHARD_DIR... [--out DIR]``: merge the shards of a campaign into one directory.

A campaign too large for one process runs in shards (``campaign.shard=i campaign.shards=n``),
each in its own run directory with its own robots (robot b's scenario is drawn from (seed, b)
whichever shard runs it, :mod:`nnmpc.sim.campaign`); typically one Hydra multirun::

    nnmpc-run -m hydra/launcher=submitit_slurm experiment=campaign_s2 campaign.robots=1024 \\
        campaign.shards=8 campaign.shard='range(8)'
    nnmpc-aggregate multirun/DATE/TIME          # the sweep directory stands for its runs 0 … 7
    nnmpc-report multirun/DATE/TIME/merged      # the distributions over all 1024 robots

The merged directory (default ``merged/`` in the shards' common parent) is a campaign directory
(format: :mod:`nnmpc.report.data`): ``metrics.json`` with every robot's metrics in robot order,
the aggregate and counts over all of them and a ``shards`` list; ``timeseries.npz`` with the
robots of all shards along the robot axis; ``config.yaml`` (the campaign as one shard).

The shards must be of one campaign: the same config except ``campaign.shard`` (and paths), the
same sample times, no robot twice, and every robot present (``--partial`` merges what is there).
A problem exits with status 2 naming the directory and the reason. A sweep directory's earlier
merge (a run directory whose ``metrics.json`` has ``shards``) is not taken for a shard, so
``--overwrite`` can be repeated. The merged files are written into a staging directory inside
``--out`` and moved into place together (``metrics.json`` last); when they cannot be written (a
read-only ``--out``, a full disk) the script exits with status 4 and nothing is left half-written.
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nnmpc.errors import EXIT_OUTPUT_ERROR, OutputError, UserError, output_error

__all__ = ["AggregateError", "main", "merge_shards", "shard_directories"]

log = logging.getLogger(__name__)

PROG = "nnmpc-aggregate"
#: config keys that may differ between the shards of one campaign
SHARD_KEYS = ("campaign.shard", "run_dir", "overwrite", "progress", "torch_threads", "logger.", "hydra.")


class AggregateError(UserError, ValueError):
    """The shard directories cannot be merged; the message names the directory and why."""


def shard_directories(paths: Sequence[str | Path]) -> list[Path]:
    """The run directories named by ``paths``: a directory with a ``metrics.json`` is one; one
    without (a multirun sweep's directory) stands for its subdirectories that have one."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise AggregateError(f"{p}: not a directory")
        if (p / "metrics.json").is_file():
            out.append(p)
            continue
        runs = sorted((d for d in p.iterdir() if (d / "metrics.json").is_file() and not _is_merge(d)),
                      key=lambda d: d.name)
        if not runs:
            raise AggregateError(f"{p}: holds no metrics.json, nor run directories with one (is it a campaign "
                                 "shard's run directory or a multirun sweep's directory?)")
        out += runs
    return out


def _is_merge(d: Path) -> bool:
    """Whether the run directory ``d`` holds an earlier merge (its ``metrics.json`` lists ``shards``)."""
    try:
        return "shards" in json.loads((d / "metrics.json").read_text())
    except (OSError, ValueError, TypeError):
        return False


def _write_merge(out: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` {name: bytes} into ``out``: into a staging directory inside it first, then
    moved into place (the last name last); raises :class:`OutputError` with nothing half-written."""
    import shutil
    import tempfile

    from nnmpc.io import atomic_write_bytes

    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".merge-", dir=out))
    except OSError as exc:
        raise output_error(f"--out {out}", exc, "nothing was written") from exc
    try:
        for name, data in files.items():
            atomic_write_bytes(stage / name, data)
        for name in files:
            os.replace(stage / name, out / name)
    except OSError as exc:
        raise output_error(f"--out {out}", exc, "nothing was written (an earlier merge there is unchanged)") from exc
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _load(d: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, Any]]:
    import zipfile

    from omegaconf import OmegaConf

    try:
        metrics = json.loads((d / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise AggregateError(f"{d / 'metrics.json'}: not readable JSON ({exc})") from exc
    if not isinstance(metrics, dict) or not isinstance(metrics.get("robots"), list) or "campaign" not in metrics:
        raise AggregateError(f"{d / 'metrics.json'}: not a campaign shard's metrics (no 'robots' and 'campaign'; "
                             "was it run with campaign.robots > 1?)")
    try:
        with np.load(d / "timeseries.npz", allow_pickle=False) as z:
            ts = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise AggregateError(f"{d / 'timeseries.npz'}: not readable ({type(exc).__name__}: {exc})") from exc
    try:
        cfg = OmegaConf.to_container(OmegaConf.load(d / "config.yaml"), resolve=False)
    except Exception as exc:  # a missing file or bad YAML: either way the shard is unusable
        raise AggregateError(f"{d / 'config.yaml'}: not readable ({type(exc).__name__}: {exc})") from exc
    return metrics, ts, cfg  # type: ignore[return-value]


def _flat(cfg: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(cfg, dict):
        return {prefix: cfg}
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _campaign_keys(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in _flat(cfg).items() if not any(k == p or k.startswith(p) for p in SHARD_KEYS)}


def merge_shards(dirs: Sequence[str | Path], out: str | Path | None = None, partial: bool = False,
                 overwrite: bool = False) -> Path:
    """Merge the campaign shards in ``dirs`` (see :func:`shard_directories`) into ``out``
    (default: ``merged`` in their common parent); returns ``out``. Raises :class:`AggregateError`."""
    shard_dirs = shard_directories(dirs)
    loaded = [(d, *_load(d)) for d in shard_dirs]
    _check_same_campaign(loaded)
    first_dir, first_m, first_ts, first_cfg = loaded[0]
    total = int(first_m["campaign"]["robots"])
    missing = _missing_robots(loaded, total, partial)
    out = Path(out) if out is not None else Path(os.path.commonpath([str(d.resolve()) for d in shard_dirs])) / "merged"
    if out.resolve() in {d.resolve() for d in shard_dirs}:
        raise AggregateError(f"--out {out}: is one of the shard directories")
    if (out / "metrics.json").exists() and not overwrite:
        raise AggregateError(f"--out {out}: already holds a metrics.json (--overwrite replaces it)")
    order = sorted(range(len(loaded)), key=lambda i: min(int(r["robot"]) for r in loaded[i][1]["robots"]))
    loaded = [loaded[i] for i in order]
    series = {"t": first_ts["t"]}
    for key in first_ts:
        if key != "t":
            series[key] = np.concatenate([ts[key] for _, _, ts, _ in loaded], axis=0)
    metrics = _merged_metrics(loaded, total, missing)
    buf = io.BytesIO()
    np.savez_compressed(buf, **series)  # type: ignore[arg-type]
    from omegaconf import OmegaConf

    cfg = dict(first_cfg)
    cfg["campaign"] = {**(cfg.get("campaign") or {}), "shard": 0, "shards": 1}
    cfg["run_dir"] = str(out)
    from nnmpc.io import json_bytes

    _write_merge(out, {"timeseries.npz": buf.getvalue(),
                       "config.yaml": OmegaConf.to_yaml(OmegaConf.create(cfg)).encode(),
                       "metrics.json": json_bytes(metrics)})
    return out


Shard = tuple[Path, dict[str, Any], dict[str, Any], dict[str, Any]]
"""A shard's directory, metrics, time series and config."""


def _check_same_campaign(loaded: list[Shard]) -> None:
    """Every shard has the first's campaign keys, sample times and series."""
    first_dir, _, first_ts, first_cfg = loaded[0]
    reference = _campaign_keys(first_cfg)
    for d, _, ts, cfg in loaded[1:]:
        keys = _campaign_keys(cfg)
        differ = sorted(k for k in set(keys) | set(reference) if repr(keys.get(k)) != repr(reference.get(k)))
        if differ:
            shown = ", ".join(f"{k}={keys.get(k)!r} (vs {reference.get(k)!r} in {first_dir})" for k in differ[:5])
            raise AggregateError(f"{d}: not a shard of the same campaign as {first_dir}: {shown}")
        if "t" not in ts or "t" not in first_ts or not np.array_equal(ts["t"], first_ts["t"]):
            raise AggregateError(f"{d / 'timeseries.npz'}: its sample times differ from {first_dir}'s "
                                 f"({len(ts.get('t', []))} against {len(first_ts.get('t', []))} samples)")
        if set(ts) != set(first_ts):
            raise AggregateError(f"{d / 'timeseries.npz'}: series {sorted(set(ts) ^ set(first_ts))} are in one of "
                                 f"it and {first_dir} only")


def _missing_robots(loaded: list[Shard], total: int, partial: bool) -> list[int]:
    """The campaign's robots in no shard (refused unless ``partial``); a robot in two is refused."""
    owner: dict[int, Path] = {}
    for d, m, _, _ in loaded:
        for r in m["robots"]:
            b = int(r["robot"])
            if b in owner:
                raise AggregateError(f"{d}: robot {b} is also in {owner[b]} (the same shard twice?)")
            owner[b] = d
    missing = sorted(set(range(total)) - set(owner))
    if missing and not partial:
        shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
        raise AggregateError(f"{len(missing)} of the campaign's {total} robots are in none of the directories "
                             f"(robots {shown}); give every shard's directory, or --partial to merge what is there")
    return missing


def _merged_metrics(loaded: list[Shard], total: int, missing: list[int]) -> dict[str, Any]:
    """The merged campaign's ``metrics.json`` (shards in robot order)."""
    from nnmpc.sim.campaign import Campaign
    from nnmpc.sim.metrics import aggregate, campaign_counts

    first_m = loaded[0][1]
    robots = sorted((r for _, m, _, _ in loaded for r in m["robots"]), key=lambda r: int(r["robot"]))
    merged_campaign = Campaign(total, int(first_m["campaign"].get("record", 4)), 0, 1,
                               str(first_m["campaign"].get("device", "cpu"))).describe()
    merged_campaign["robots_here"] = len(robots)
    metrics: dict[str, Any] = {
        "job": "campaign",
        "complete": all(bool(m.get("complete")) for _, m, _, _ in loaded) and not missing,
        "samples_planned": first_m.get("samples_planned"),
        "samples": min(int(m.get("samples", 0)) for _, m, _, _ in loaded),
        "campaign": merged_campaign,
        "robots": robots,
        "aggregate": aggregate(robots),
        "counts": campaign_counts(robots),
        "missing_robots": missing,
        "settings": {**first_m.get("settings", {}), "robots": total},
        "events": sorted((e for _, m, _, _ in loaded for e in m.get("events", [])),
                         key=lambda e: (e.get("t", 0.0), e.get("robot", 0))),
        "actuator_warnings": sorted({w for _, m, _, _ in loaded for w in m.get("actuator_warnings", [])}),
        "shards": [{"run_dir": str(d), "shard": m["campaign"].get("shard"),
                    "first_robot": m["campaign"].get("first_robot"), "robots": len(m["robots"]),
                    "complete": m.get("complete"), "wall_time_s": m.get("wall_time_s")} for d, m, _, _ in loaded],
        "wall_time_s": sum(float(m.get("wall_time_s") or 0.0) for _, m, _, _ in loaded),
    }
    return metrics


def main(argv: list[str] | None = None) -> None:
    """Console script ``nnmpc-aggregate SHARD_DIR... [--out DIR] [--partial] [--overwrite]``."""
    from nnmpc.cli import exit_user_error
    from nnmpc.sim.campaign import campaign_summary_table

    doc = __doc__ or ""
    ap = argparse.ArgumentParser(prog=PROG, description=doc.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("shard_dirs", nargs="+", metavar="SHARD_DIR",
                    help="a shard's run directory, or a multirun sweep's directory (its runs)")
    ap.add_argument("--out", default=None, help="the merged campaign directory (default: merged/ in the shards' "
                                                "common parent)")
    ap.add_argument("--partial", action="store_true", help="merge even when some of the campaign's robots are missing")
    ap.add_argument("--overwrite", action="store_true", help="replace an earlier merge in --out")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        out = merge_shards(args.shard_dirs, args.out, partial=args.partial, overwrite=args.overwrite)
    except AggregateError as exc:
        exit_user_error(exc, PROG, "nothing was written")
    except OutputError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        raise SystemExit(EXIT_OUTPUT_ERROR) from None
    metrics = json.loads((out / "metrics.json").read_text())
    print(campaign_summary_table(metrics))  # noqa: T201 - the console script's report
    print(f"merged {len(metrics['shards'])} shard(s) into {out}")  # noqa: T201
