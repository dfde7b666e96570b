"""The experiment runner: :func:`prepare` checks a config, :func:`run` runs it, :func:`main` is
the ``nnmpc-run`` console script (a thin ``@hydra.main``).

``nnmpc-run`` (or ``make run``) runs the default experiment and leaves ``config.yaml``,
``run.rrd`` (the Rerun recording), ``metrics.json`` and ``timeseries.npz`` in its run directory,
``outputs/DATE/HH-MM-SS-ffffff_PID`` unless ``run_dir`` names one.

Before anything is written, :func:`prepare` validates the config (:mod:`nnmpc.validation`),
builds the robot and the scenario and checks them together, loads the checkpoint the model
names, and checks the logger's target; :func:`run` then claims the run directory
(:mod:`nnmpc.rundir`: one live run per directory, another run's files only replaced with
``overwrite=true``). The check builds the controller once (every constructor checks its own
keys), so a value a constructor rejects is reported before Hydra's files, ``config.yaml`` or
``runner.log`` exist. A user error (:class:`nnmpc.errors.UserError`) reaches a console user as
one block on stderr with exit status 2; a finished run whose controller did not control (its
health verdict, :func:`nnmpc.sim.metrics.health`) exits with status 3 and says why; results that
cannot be written (:class:`nnmpc.errors.OutputError`: a full disk) exit with status 4, saying
what was kept.

Interrupts: the first Ctrl-C or SIGTERM stops the run (the loop writes its partial results);
further ones are ignored until the results are written. The final ``metrics.json`` write of a
finished run is never interrupted.
"""

from __future__ import annotations

import errno
import logging
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.cli import conf_dir, exit_user_error, precheck, without_hydra
from nnmpc.errors import (
    EXIT_INTERRUPTED,
    EXIT_NOT_CONTROLLED,
    EXIT_OUTPUT_ERROR,
    ConfigError,
    OutputError,
    RecordingError,
    UserError,
    debug_requested,
    describe,
    find_user_error,
    output_error,
)
from nnmpc.io import atomic_write_bytes, write_json_atomic
from nnmpc.rundir import RunLock, claim_run_dir, default_run_dir, register_resolvers
from nnmpc.runspec import RunSpec
from nnmpc.validation import check_targets, snap_event_times, validate_config, validate_world, validate_worlds

if TYPE_CHECKING:
    from nnmpc.sim.record import Observer

log = logging.getLogger(__name__)

CONF_DIR = str(conf_dir())
JOBS = ("closed_loop", "open_loop")
PROG = "nnmpc-run"
DEFAULT_VIEWER_PORT = 9876
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.EIO}
"""The errors of a write that the machine refused (full disk, read-only, no permission)."""


def validate(cfg: DictConfig) -> None:
    """Check every key before anything is built (see :mod:`nnmpc.validation`)."""
    if cfg.get("job") not in JOBS:
        raise ConfigError(f"job={cfg.get('job')!r} is invalid: allowed one of {list(JOBS)}")
    validate_config(cfg)
    check_targets(cfg)


@dataclass
class Prepared:
    """What :func:`prepare` built and found: the robot, each robot's draw of the scenario
    (:class:`~nnmpc.sim.campaign.Draw`, one per robot of this shard; none for the open loop),
    notes (times moved onto the sample grid) and warnings (a moving target out of reach)."""

    robot: Any
    draws: list[Any] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    spec: RunSpec | None = None
    """The run's n, T, N_P, N_C and u_max (built once, here, from the robot and the config)."""

    @property
    def scenario(self) -> Any | None:
        """The first robot's scenario (a single run's), None for the open loop."""
        return self.draws[0].scenario if self.draws else None

    @property
    def scenarios(self) -> list[Any]:
        return [d.scenario for d in self.draws]


def _as_user_error(exc: BaseException) -> BaseException | None:
    """``exc`` as a :class:`UserError` if it is, or wraps, one (Hydra wraps what targets raise)."""
    user = find_user_error(exc)
    if user is None:
        return None
    return user if isinstance(user, UserError) else ConfigError(describe(user))


def _build(cfg: DictConfig, node: str, **kwargs: Any) -> Any:
    try:  # plain dicts and lists for the target (nothing below the runner takes a DictConfig)
        return instantiate(cfg[node], _convert_="all", **kwargs)
    except Exception as exc:
        user = _as_user_error(exc)
        if user is None:
            raise
        raise user from exc


def _check_model(cfg: DictConfig, robot: Any) -> None:
    """The learned model's checkpoint loads and fits the robot and the sample time."""
    from nnmpc.predictors.checkpoint import (
        CheckpointMismatchError,
        CheckpointNotFoundError,
        load_checkpoint,
        resolve_checkpoint_path,
        robot_checkpoint_path,
    )

    model = cfg.get("model") or {}
    if model.get("kind") != "learned" and not str(model.get("_target_", "")).endswith("build_learned_model"):
        return
    name = model.get("checkpoint")
    try:
        path = name or robot_checkpoint_path(robot)
        load_checkpoint(path, robot, float(cfg.sample_time), target=model.get("target"))
    except (CheckpointMismatchError, CheckpointNotFoundError) as exc:
        msg = str(exc)
        if name:
            msg = msg.removeprefix(f"{resolve_checkpoint_path(name)}: ")
        raise type(exc)(f"model.checkpoint={name!r}: {msg}") from None


#: the config node whose target builds what a module of the package is part of (for a
#: constructor's error that does not name its key)
_NODE_PACKAGES = {"object_predictor": "nnmpc.predictors.moving_object", "model": "nnmpc.predictors",
                  "adaptation": "nnmpc.adaptation", "solver": "nnmpc.mpc.solvers", "disturbance": "nnmpc.estimation",
                  "controller": "nnmpc.controller", "cost": "nnmpc.mpc.costs", "mpc": "nnmpc.mpc.objective"}


def _failed_node(exc: BaseException) -> str:
    """The config node whose constructor raised ``exc`` (from the innermost frame of the package
    that builds it), ``controller`` when none is found."""
    frames = []
    tb = exc.__traceback__
    while tb is not None:
        frames.append(str(tb.tb_frame.f_globals.get("__name__", "")))
        tb = tb.tb_next
    for module in reversed(frames):
        for node, package in _NODE_PACKAGES.items():  # the more specific package first
            if module == package or module.startswith(package + "."):
                return node
    return "controller"


def _check_controller(cfg: DictConfig, robot: Any, draws: list[Any]) -> None:
    """Build the controller once for the first robot (model, adaptation, forecaster, cost,
    solver, disturbance estimator: every constructor's own checks of its keys), before anything
    is written; what a constructor rejects becomes a :class:`ConfigError` naming the key (the
    constructor's message names it, else the node it belongs to). Nothing built is kept."""
    from nnmpc.sim.build import build_controller

    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)  # the run's own build logs its notes once
    try:
        build_controller(cfg, robot, [draws[0].scenario], device="cpu")
    except Exception as exc:
        user = _as_user_error(exc)
        if user is not None:
            raise user from exc
        cause: BaseException = exc
        while type(cause).__name__ == "InstantiationException" and cause.__cause__ is not None:
            cause = cause.__cause__
        if not isinstance(cause, (ValueError, TypeError)):
            raise
        msg = str(cause).strip()
        head = msg.split("=", 1)[0].split(":", 1)[0]
        if not any(head == node or head.startswith(node + ".") for node in _NODE_PACKAGES):
            msg = f"{_failed_node(cause)}: {msg}"
        raise ConfigError(f"invalid config: {msg}") from exc
    finally:
        logging.disable(previous)


def _check_profile(cfg: DictConfig, robot: Any) -> None:
    """The open loop's input profile builds and drives every joint."""
    from nnmpc.scenarios.profiles import build_profile

    try:
        profile = build_profile(OmegaConf.to_container(cfg.profile, resolve=True), robot)
    except Exception as exc:
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        if isinstance(cause, ValueError):  # the profiles' constructors name the key they reject
            raise ConfigError(str(cause)) from exc
        raise
    n = getattr(profile, "n_joints", robot.n_joints)
    if n != robot.n_joints:
        raise ConfigError(f"profile: gives {n} inputs, the robot has {robot.n_joints} joints "
                          "(profile=random fits any arm)")


def _check_logger(cfg: DictConfig) -> None:
    """A live viewer to stream to answers, and an absolute recording path has a directory."""
    lg = cfg.get("logger") or {}
    if not lg.get("enabled", True):
        return
    connect = lg.get("connect")
    if connect:
        url = urlsplit(str(connect).removeprefix("rerun+"))
        host, port = url.hostname or "127.0.0.1", url.port or DEFAULT_VIEWER_PORT
        try:
            with socket.create_connection((host, port), timeout=2.0):
                pass
        except OSError as exc:
            raise ConfigError(f"logger.connect={connect!r} is invalid: no viewer answers at {host}:{port} "
                              f"({exc.strerror or exc}); allowed the address of a running Rerun viewer "
                              "(start one with `rerun`), or null") from None
    path = lg.get("path")
    if path and Path(path).is_absolute() and not Path(path).parent.is_dir():
        raise ConfigError(f"logger.path={path!r} is invalid: {Path(path).parent} is not a directory")


def prepare(cfg: DictConfig) -> Prepared:
    """Everything that can be checked before a run, in order; raises a :class:`UserError`
    (:class:`ConfigError`, ``ScenarioConfigError``, ``CheckpointMismatchError``, ...) naming the
    key, the value and what is allowed. Moves fault times onto the sample grid in ``cfg``."""
    validate(cfg)
    notes = snap_event_times(cfg)
    robot = _build(cfg, "robot")
    spec = RunSpec.from_config(cfg, robot)
    if cfg.job == "closed_loop":
        from nnmpc.sim.campaign import draw_scenarios

        draws = draw_scenarios(cfg, n_joints=spec.n_joints)
        notes += _snapped_notes(draws, spec.sample_time)
        warnings = validate_worlds(cfg, robot, [d.scenario for d in draws], [d.robot for d in draws])
        _check_model(cfg, robot)
        _check_controller(cfg, robot, draws)
    else:
        draws = []
        warnings = validate_world(cfg, robot, None)
        _check_profile(cfg, robot)
    _check_logger(cfg)
    return Prepared(robot, draws, notes, warnings, spec)


def _snapped_notes(draws: list[Any], sample_time: float) -> list[str]:
    """One note per drawn event time moved onto the sample grid (one per key for a campaign)."""
    by_key: dict[str, list[tuple[int, float, float]]] = {}
    for d in draws:
        for key, old, new in d.snapped:
            by_key.setdefault(key, []).append((d.robot, old, new))
    notes = []
    for key, moved in by_key.items():
        if len(draws) == 1:
            _, old, new = moved[0]
            notes.append(f"{key}={old:g} s (drawn) is between samples (T={sample_time:g} s): moved to the next "
                         f"sample, {new:g} s")
        else:
            notes.append(f"{key}: the drawn times of {len(moved)} of {len(draws)} robots were between samples "
                         f"(T={sample_time:g} s) and moved to the next sample")
    return notes


class _Interrupts:
    """The SIGINT/SIGTERM handler of a run: the first signal raises KeyboardInterrupt (the loop
    then writes its partial results), later ones are ignored with a note, so they cannot cut those
    writes short; while ``deferring`` (the final writes of a finished run) every signal is only
    counted."""

    def __init__(self) -> None:
        self.received = 0
        self.deferring = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.received += 1
        if self.received == 1 and not self.deferring:
            raise KeyboardInterrupt(f"signal {signum}")
        sys.stderr.write(f"\n{PROG}: signal {signum} ignored: the run's results are being written "
                         "(SIGKILL or Ctrl-\\ aborts)\n")
        sys.stderr.flush()

    def install(self) -> dict[signal.Signals, Any]:
        """Handle SIGINT and SIGTERM; returns the handlers it replaced."""
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        for s in previous:
            signal.signal(s, self)
        return previous


_SIGNALS = _Interrupts()


@contextmanager
def _interrupts(final: bool = False) -> Iterator[_Interrupts]:
    """Run the block under :data:`_SIGNALS` (see :class:`_Interrupts`); ``final=True`` defers
    every signal. The console script installs the handler for its whole process (a signal after
    the run stopped is ignored too); elsewhere (the Python API) it is installed for the block and
    the previous handlers come back after it. Main thread only (elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield _SIGNALS
        return
    installed = signal.getsignal(signal.SIGINT) is _SIGNALS
    previous = {} if installed else _SIGNALS.install()
    if not installed:
        _SIGNALS.received = 0
    deferring = _SIGNALS.deferring
    _SIGNALS.deferring = deferring or final
    try:
        yield _SIGNALS
    finally:
        _SIGNALS.deferring = deferring
        for s, h in previous.items():
            signal.signal(s, h)


def resolve_run_dir(cfg: DictConfig) -> Path:
    """The run directory: ``cfg.run_dir``, else Hydra's output directory, else a fresh
    ``outputs/DATE/HH-MM-SS-ffffff_PID`` under the working directory."""
    if cfg.get("run_dir"):
        return Path(cfg.run_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ValueError, ImportError):
        return default_run_dir()


def run(cfg: DictConfig, prepared: Prepared | None = None) -> dict[str, Any]:
    """Run the experiment ``cfg`` and return its metrics (also written to ``metrics.json``).

    Raises a :class:`UserError` before anything is written when the config is invalid (see
    :func:`prepare`) or the run directory cannot be claimed; :class:`RecordingError` after the
    results are written when the recording failed.
    """
    prepared = prepare(cfg) if prepared is None else prepared
    run_dir = resolve_run_dir(cfg)
    lock = claim_run_dir(run_dir, overwrite=bool(cfg.get("overwrite", False)))
    wrote_results = False
    try:
        for note in prepared.notes:
            log.info("%s", note)
        for warning in prepared.warnings:
            log.warning("%s", warning)
        if lock.removed:
            log.warning("overwrite=true: removed %s of an earlier run in %s", ", ".join(lock.removed), run_dir)
        torch.set_num_threads(int(cfg.torch_threads))
        torch.manual_seed(int(cfg.seed))
        try:
            atomic_write_bytes(run_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True).encode())
        except OSError as exc:
            raise output_error(run_dir / "config.yaml", exc, "nothing was run") from exc
        t0 = time.perf_counter()
        with _interrupts():
            try:
                if cfg.job == "open_loop":
                    from nnmpc.sim.open_loop import run_open_loop

                    metrics = run_open_loop(cfg, run_dir, prepared.robot)
                else:
                    from nnmpc.sim.closed_loop import run_closed_loop

                    assert prepared.draws  # prepare() draws them for closed loops
                    metrics = run_closed_loop(cfg, run_dir, progress=bool(cfg.get("progress", True)),
                                              robot=prepared.robot, scenarios=prepared.draws,
                                              observers=recording_observers(cfg, run_dir))
            except OSError as exc:  # the loop could not write its results (a full disk, ...)
                wrote_results = (run_dir / "metrics.json").exists()
                if exc.errno not in WRITE_ERRNOS:
                    raise
                raise output_error(run_dir, exc, kept_results(run_dir)) from exc
            except BaseException:
                wrote_results = (run_dir / "metrics.json").exists()
                raise
        with _interrupts(final=True) as signals:
            before = signals.received
            metrics["wall_time_s"] = time.perf_counter() - t0
            metrics["run_dir"] = str(run_dir)
            wrote_results = True  # the loop wrote them; this write only adds the wall time and the path
            try:
                write_json_atomic(run_dir / "metrics.json", metrics)
            except OSError as exc:
                raise output_error(run_dir / "metrics.json", exc, kept_results(run_dir)) from exc
            late = signals.received > before
        log.info("metrics written to %s", run_dir / "metrics.json")
        if late:
            log.warning("interrupt received while the results were written; they are complete")
        if metrics.get("recording_error"):
            raise RecordingError(f"the recording failed after the run: {metrics['recording_error']}; "
                                 f"metrics.json and timeseries.npz are complete in {run_dir}")
        return metrics
    except Exception as exc:
        if not wrote_results and find_user_error(exc) is not None:
            (run_dir / "config.yaml").unlink(missing_ok=True)
            lock.discard()
        raise
    finally:
        lock.release()


def recording_observers(cfg: DictConfig, run_dir: Path) -> list[Observer]:
    """The closed loop's recording observer (:func:`recording_observer`), none with
    ``logger.enabled=false``: a disabled logger records nothing, so the loop neither lays out its
    scene each sample nor loads the Rerun SDK (about 0.4 s)."""
    lg = cfg.get("logger")
    if lg is not None and not lg.get("enabled", True):
        return []
    return [recording_observer(cfg, run_dir)]


def recording_observer(cfg: DictConfig, run_dir: Path) -> Observer:
    """The closed loop's Rerun recording (``cfg.logger``, a relative path inside ``run_dir``), an
    observer of the loop that opens its logger when the run starts."""
    from nnmpc.sim.closed_loop import resolve_path
    from nnmpc.viz.observer import RecordingObserver

    return RecordingObserver(lambda: instantiate(cfg.logger, path=resolve_path(cfg.logger.get("path"), run_dir)))


def kept_results(run_dir: Path) -> str:
    """What a run directory holds after a failed write: whether ``metrics.json`` is complete or
    partial (its ``complete`` key), how many samples it covers, and whether ``timeseries.npz``
    is there."""
    import json

    path = run_dir / "metrics.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        m = None
    series = "timeseries.npz" if (run_dir / "timeseries.npz").exists() else "no timeseries.npz"
    if not isinstance(m, dict):
        return f"kept in {run_dir}: no readable metrics.json, {series}"
    state = ("complete" if m.get("complete") else
             f"partial, complete=false: {m.get('samples')} of {m.get('samples_planned')} samples")
    return f"kept in {run_dir}: metrics.json ({state}, as the loop last wrote it) and {series}"


def not_controlled(metrics: dict[str, Any]) -> str | None:
    """Why the controller did not control in a run (its robots' health verdicts,
    :func:`nnmpc.sim.metrics.health`), None when it did."""
    robots = metrics["robots"] if isinstance(metrics.get("robots"), list) else [metrics]
    bad = [(r.get("robot", 0), (r.get("health") or {}).get("reason")) for r in robots
           if (r.get("health") or {}).get("controlled") is False]
    if not bad:
        return None
    if len(robots) == 1:
        return f"the controller did not control: {bad[0][1]}"
    shown = "; ".join(f"robot {b}: {why}" for b, why in bad[:3]) + ("; ..." if len(bad) > 3 else "")
    return f"the controller did not control {len(bad)} of {len(robots)} robots ({shown})"


def summary_table(metrics: dict[str, Any]) -> str:
    """The metrics as an aligned two-column table (nested values flattened with dots); a
    campaign's as its aggregate table (:func:`nnmpc.sim.campaign.campaign_summary_table`)."""
    if isinstance(metrics.get("robots"), list):
        from nnmpc.sim.campaign import campaign_summary_table

        return campaign_summary_table(metrics)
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


_CLAIMED: list[RunLock] = []
"""The console script's claim on its run directory, made before Hydra starts (see :func:`main`)."""


@dataclass
class _Prechecked:
    """What :func:`_precheck` prepared, kept for the run Hydra then starts with the same config."""

    config: Any
    """The task config as composed, before :func:`prepare` moved event times (unresolved plain
    containers: what Hydra's composition of the same command line must equal)."""
    prepared: Prepared
    records: list[logging.LogRecord]
    """What :func:`prepare` logged, held back until Hydra has set up the run's logging."""


_PRECHECKED: list[_Prechecked] = []
"""At most one: the single run's preparation, made before Hydra starts and taken by :func:`_task`."""


class _Holder(logging.Handler):
    """A handler that keeps the records it is handed."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextmanager
def _held_logs() -> Iterator[list[logging.LogRecord]]:
    """The log records of the block, every level, kept instead of shown by the root logger's
    handlers (before Hydra has set up logging, Python would only print the warnings on stderr);
    replayed (:func:`_replay`) when the block raises."""
    holder, root = _Holder(), logging.getLogger()
    level, handlers = root.level, root.handlers[:]
    root.handlers = [holder]
    root.setLevel(logging.DEBUG)
    failed = False
    try:
        yield holder.records
    except BaseException:
        failed = True
        raise
    finally:
        root.handlers = handlers
        root.setLevel(level)
        if failed:
            _replay(holder.records)


def _replay(records: list[logging.LogRecord]) -> None:
    """Hand held records to their loggers' handlers as configured now (levels included)."""
    for record in records:
        logger = logging.getLogger(record.name)
        if logger.isEnabledFor(record.levelno):
            logger.handle(record)


def _precheck(cfg: DictConfig) -> None:
    """Before Hydra starts (single runs): everything :func:`prepare` checks, then claim the run
    directory so that Hydra's own files never land in another live run's directory. What was
    prepared is kept for :func:`_task` (:func:`_take_prechecked`), so the run does not build the
    robot, draw the scenario and build the controller a second time."""
    run_dir = Path(cfg.run_dir) if cfg.get("run_dir") else Path(cfg.hydra.run.dir)
    task_cfg = without_hydra(cfg)
    composed = OmegaConf.to_container(task_cfg, resolve=False)
    _PRECHECKED.clear()
    with _held_logs() as records:
        task_cfg = _resolved(task_cfg)
        prepared = prepare(task_cfg)
    _PRECHECKED.append(_Prechecked(composed, prepared, records))
    _CLAIMED.append(claim_run_dir(run_dir, overwrite=bool(task_cfg.get("overwrite", False))))


def _resolved(cfg: DictConfig) -> DictConfig:
    """A copy of ``cfg`` with every interpolation replaced by its value (struct flag kept). The
    checks, the builds and ``config.yaml`` read each key several times, and OmegaConf parses an
    interpolation anew at each read (``${nnmpc.default:}`` alone stands for ~200 keys): resolving
    once takes about 0.15 s off a run's start."""
    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    assert isinstance(out, DictConfig)
    OmegaConf.set_struct(out, OmegaConf.is_struct(cfg))
    return out


def _take_prechecked(cfg: DictConfig) -> Prepared | None:
    """The preparation :func:`_precheck` made, if it was made from ``cfg`` (the config Hydra
    composed for the run, unresolved, equals the precheck's), else None (:func:`run` prepares).
    Moves ``cfg``'s event times onto the sample grid as :func:`prepare` would, and logs what
    preparing logged, now that Hydra has set up the run's logging. Taken once."""
    if not _PRECHECKED:
        return None
    pre = _PRECHECKED.pop()
    if OmegaConf.to_container(cfg, resolve=False) != pre.config:
        return None
    snap_event_times(cfg)
    _replay(pre.records)
    return pre.prepared


def _task(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    try:
        prepared = _take_prechecked(cfg)
        metrics = run(_resolved(cfg), prepared)
    except KeyboardInterrupt:
        if multirun:
            raise
        sys.stderr.write(f"\n{PROG}: interrupted; the partial results are in {resolve_run_dir(cfg)}\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
    except OutputError as exc:
        if multirun or debug_requested(cfg.get("debug", False)):
            raise
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        raise SystemExit(EXIT_OUTPUT_ERROR) from None
    except Exception as exc:
        user = find_user_error(exc)
        if user is None or multirun or debug_requested(cfg.get("debug", False)):
            raise
        outcome = (f"the results are in {resolve_run_dir(cfg)}" if isinstance(user, RecordingError)
                   else "nothing was run")
        exit_user_error(user, PROG, outcome)
    print(summary_table(metrics))  # noqa: T201 - the console script's report
    why = not_controlled(metrics)
    if why is not None and not multirun:
        sys.stderr.write(f"{PROG}: {why}; the results are in {resolve_run_dir(cfg)} (health in metrics.json)\n")
        raise SystemExit(EXIT_NOT_CONTROLLED)


def main() -> None:
    """Console script ``nnmpc-run``: Hydra command line around :func:`run`."""
    import hydra

    register_resolvers()
    _SIGNALS.install()
    _PRECHECKED.clear()
    try:
        precheck(PROG, "config", _precheck)
        hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")(_task)()
    except KeyboardInterrupt:
        sys.stderr.write(f"\n{PROG}: interrupted before the run started; nothing was run\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
    finally:
        for lock in _CLAIMED:  # still held: Hydra stopped before the run began; nothing ran there
            if lock.held:
                lock.discard()
        if _SIGNALS.received:  # stopping: no later signal may kill the interpreter's shutdown either
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, signal.SIG_IGN)
