"""Validation before a run: every value against its meaning, the world against the robot.

Three stages, each raising one :class:`ConfigError` with one line per bad key (the key as the
user typed it, the value, what is allowed):

- :func:`validate_config`: the composed config alone (and the robot's joint count, read from
  its description), before anything is built. Group configs are checked only for the keys they
  have, so a custom solver or forecaster with other options passes to its own constructor
  (the runner builds the controller once before anything is written, so every constructor's
  own checks run then; :func:`check_targets` checks that every key of a ``_target_`` node is a
  parameter of its target). Every number anywhere in the config must be finite and at most
  :data:`MAX_MAGNITUDE`; the sizes that multiply into memory and time (``mpc.horizon``,
  ``plant.substeps``, ``solver.multi_start``, ``campaign.robots``, the duration) have bounds,
  the message giving what the value would need.
- :func:`snap_event_times`: fault and event times off the sample grid move to the next sample
  (they would otherwise never fire); returns the notes to log.
- :func:`validate_world`: the built robot and scenario together: start angles inside the joint
  limits, no obstacle through the arm at t = 0, reference points the arm can reach, no mass
  change that makes a mass negative.

A scenario family (values that are distributions, :mod:`nnmpc.scenarios.families`) is checked in
two steps: :func:`validate_config` checks the distributions themselves, and each robot's draw is
checked as a plain scenario (:func:`check_scenario_draw`, :func:`snap_scenario_times`, then
:func:`validate_worlds`), the messages naming the robot (:func:`robot_errors`).

:func:`validate_pretrain_config` checks ``conf/pretrain.yaml``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from nnmpc.errors import ConfigError
from nnmpc.scenarios import families

__all__ = ["ConfigError", "check_scenario_draw", "check_targets", "robot_errors", "snap_event_times",
           "snap_scenario_times", "validate_config", "validate_pretrain_config", "validate_world", "validate_worlds"]

Rule = tuple[str, Callable[[Any], bool], str]

MAX_SEED = 2**63 - 1
"""The largest seed: torch's and numpy's generators take seeds in [0, 2**63 - 1]."""
MAX_MAGNITUDE = 1.0e100
"""The largest magnitude of a number in a config: a larger one overflows float64 in the
products the cost and the solver form (a weight times a squared residual times a curvature);
a weight of 1e308 turns every cost into inf and every input into 0."""
MAX_HORIZON = 1000
"""The longest prediction horizon N_P (samples): the solver's work per sample grows with N_P and
its curvature with N_P**2 (200 times the paper's N_P = 5)."""
MAX_SUBSTEPS = 10_000
"""The most RK4 steps per sample period (1000 times the default 10)."""
MAX_MULTI_START = 1024
"""The most solver starts per problem (each start is a full solve per sample)."""


def max_threads() -> int:
    """The most torch threads a run may use: the machine's CPUs (more only oversubscribe them;
    100000 exhausts the process's threads)."""
    return max(1, os.cpu_count() or 1)


def available_memory() -> int | None:
    """Bytes of memory this machine has available now (``MemAvailable``), None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def _g(n: int) -> str:
    """An integer as ``%g`` (``1e+09``), however large."""
    return f"{n:g}" if n < 10**300 else f"1e+{len(str(n)) - 1}"


def _duration(seconds: float) -> str:
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def _num(x: Any) -> bool:
    """A finite number of magnitude at most :data:`MAX_MAGNITUDE` (NaN fails every comparison)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and -MAX_MAGNITUDE <= x <= MAX_MAGNITUDE


def _number_note(x: Any) -> str:
    """Why a number fails every range: not finite, or too large (empty for other values)."""
    if isinstance(x, float) and not math.isfinite(x):
        return " (a finite number)"
    if isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) > MAX_MAGNITUDE:
        return f" (a number of magnitude <= {MAX_MAGNITUDE:g})"
    return ""


def _int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def gt(lo: float) -> Callable[[Any], bool]:
    return lambda x: _num(x) and x > lo


def ge(lo: float) -> Callable[[Any], bool]:
    return lambda x: _num(x) and x >= lo


def int_ge(lo: int) -> Callable[[Any], bool]:
    return lambda x: _int(x) and x >= lo


def open_interval(lo: float, hi: float) -> Callable[[Any], bool]:
    return lambda x: _num(x) and lo < x < hi


def _per_joint(pred: Callable[[Any], bool]) -> Callable[[Any], bool]:
    """A scalar, a list or a {joint: value} map, each value satisfying pred."""
    def check(x: Any) -> bool:
        if isinstance(x, (DictConfig, dict)):
            return all(pred(v) for v in x.values())
        if isinstance(x, (ListConfig, list, tuple)):
            return len(x) > 0 and all(pred(v) for v in x)
        return pred(x)
    return check


RULES: list[Rule] = [
    ("sample_time", gt(0), "> 0 s"),
    ("duration", gt(0), "> 0 s"),
    ("torch_threads", lambda x: _int(x) and 1 <= x <= max_threads(), f"an integer in 1..{max_threads()} (this "
     "machine's CPUs)"),
    ("seed", lambda x: _int(x) and 0 <= x <= MAX_SEED, f"an integer in 0..{MAX_SEED} (2**63 - 1)"),
    ("mpc.horizon", int_ge(1), "an integer >= 1"),
    ("plant.substeps", int_ge(1), "an integer >= 1"),
    ("robot.actuator.v_max", _per_joint(gt(0)), "> 0 V"),
    ("robot.link_radius", ge(0), ">= 0 m"),
    ("robot.gravity", _num, "a finite number, m/s^2"),
    ("robot.actuator.gear_ratios", _per_joint(lambda x: _num(x) and x != 0), "non-zero numbers (one per joint)"),
    ("robot.actuator.R_a", _per_joint(gt(0)), "> 0 ohm"),
    ("robot.actuator.K_E", _per_joint(ge(0)), ">= 0 V s/rad"),
    ("robot.actuator.K_T", _per_joint(gt(0)), "> 0 N m/A"),
    ("robot.actuator.B_m", _per_joint(ge(0)), ">= 0 N m s/rad"),
    ("robot.actuator.J_m", _per_joint(gt(0)), "> 0 kg m^2"),
    ("robot.friction.D_v", _per_joint(ge(0)), ">= 0 N m s/rad"),
    ("robot.friction.D_d", _per_joint(ge(0)), ">= 0 N m"),
    ("robot.friction.smoothing", gt(0), "> 0 rad/s"),
    ("robot.link_masses", _per_joint(gt(0)), "> 0 kg per link (or null for the URDF's)"),
    ("cost.terms.tracking.weight", ge(0), ">= 0 (Q)"),
    ("cost.terms.tracking.d_min", ge(0), ">= 0 m"),
    ("cost.terms.tracking.epsilon", ge(0), ">= 0 m"),
    ("cost.terms.obstacle.weight", ge(0), ">= 0 (R)"),
    ("cost.terms.obstacle.d_min", ge(0), ">= 0 m"),
    ("cost.terms.obstacle.smoothing", ge(0), ">= 0 m"),
    ("cost.terms.joint_velocity.limit_deg", gt(0), "> 0 deg/s (or null: the robot's)"),
    ("cost.terms.joint_velocity.weight", ge(0), ">= 0"),
    ("cost.terms.joint_limits.weight", ge(0), ">= 0"),
    ("cost.terms.joint_limits.margin", ge(0), ">= 0 rad"),
    ("cost.terms.clearance.d_safe", ge(0), ">= 0 m"),
    ("cost.terms.clearance.weight", ge(0), ">= 0"),
    ("adaptation.lam", _per_joint(open_interval(0, 1)), "0 < lambda < 1"),
    ("adaptation.eta", _per_joint(gt(0)), "> 0"),
    ("adaptation.max_error", gt(0), "> 0 rad"),
    ("adaptation.lr", gt(0), "> 0"),
    ("object_predictor.window", int_ge(3), "an integer >= 3 (pairs in the least-squares window)"),
    ("object_predictor.hidden", int_ge(1), "an integer >= 1"),
    ("object_predictor.input_scale", gt(0), "> 0 m"),
    ("object_predictor.ridge", ge(0), ">= 0"),
    ("object_predictor.min_pairs", int_ge(1), "an integer >= 1"),
    ("solver.tol", ge(0), ">= 0"),
    ("solver.gtol", ge(0), ">= 0"),
    ("scenario.duration", gt(0), "> 0 s"),
    ("scenario.capture_radius", gt(0), "> 0 m"),
    ("scenario.capture_hold", ge(0), ">= 0 s"),
    ("scenario.reference.speed", gt(0), "> 0 m/s"),
    ("scenario.reference.hold", ge(0), ">= 0 s"),
    ("scenario.reference.laps", gt(0), "> 0"),
    ("scenario.mass_delta", _num, "a finite number of kg (or null)"),
    ("scenario.faults.joint_noise_std", ge(0), ">= 0 rad"),
    ("snapshot_every", int_ge(1), "an integer >= 1 (samples)"),
    ("snapshot_seconds", gt(0), "> 0 s"),
    ("logger.trace_length", int_ge(2), "an integer >= 2"),
    ("logger.flush_every", int_ge(1), "an integer >= 1"),
    ("campaign.robots", int_ge(1), "an integer >= 1 (B, robots run together)"),
    ("campaign.record", int_ge(0), "an integer >= 0 (robots shown in the recording)"),
    ("campaign.shards", int_ge(1), "an integer >= 1"),
    ("campaign.shard", int_ge(0), "an integer >= 0 (below campaign.shards)"),
]

#: how many robots' messages a campaign's validation error lists before it counts the rest
SHOWN_ROBOTS = 5


FAULT_KEYS = ("joint_noise_std", "joint_dropout", "obstacle_dropout", "motor_gain_loss", "joint_spike",
              "solver_fault_at")
EVENT_KEYS = {
    "scenario.mass_change": ("time", "link", "delta"),
    "scenario.faults.motor_gain_loss": ("time", "joint", "factor"),
    "scenario.faults.joint_spike": ("time", "joint", "value"),
}
GRID_TOL = 1e-9
REACH_TOLERANCE_M = 0.01
"""A desired point farther than this from every configuration the arm can take is out of reach."""
REACH_POINTS = 32
"""Desired points of a path checked for reach (spread along it)."""


def _select(cfg: DictConfig | dict[str, Any], key: str) -> tuple[bool, Any]:
    """(present, value) of the dotted ``key`` in a config, or in plain dicts (one robot's draw)."""
    if isinstance(cfg, dict):
        node: Any = cfg
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return False, None
            node = node[part]
        return True, node
    sentinel = object()
    value = OmegaConf.select(cfg, key, default=sentinel, throw_on_missing=False)
    return value is not sentinel, value


def _shown(value: Any) -> Any:
    return OmegaConf.to_container(value) if isinstance(value, (DictConfig, ListConfig)) else value


def _bad(key: str, value: Any, allowed: str) -> str:
    return f"{key}={_shown(value)!r} is invalid: allowed {allowed}"


def _is_seq(x: Any) -> bool:
    return isinstance(x, (ListConfig, list, tuple))


def _is_map(x: Any) -> bool:
    return isinstance(x, (DictConfig, dict))


def n_samples(duration: float, sample_time: float) -> int:
    """Samples of a run of ``duration`` s at period ``sample_time`` (k = 0 … n − 1)."""
    return int(math.floor(duration / sample_time + GRID_TOL))


def next_sample_time(t: float, sample_time: float) -> float:
    """The first sample time k·T at or after ``t`` (times within 1e-9 of a sample are on it)."""
    k = max(0, math.ceil(t / sample_time - GRID_TOL))
    return round(k * sample_time, 12)


def _robot_joints(cfg: DictConfig) -> int | None:
    """n from the robot's description (``robot.urdf``, ``robot.ee_link``), never a default."""
    urdf = _select(cfg, "robot.urdf")[1]
    if urdf is None:
        return None
    from nnmpc.robot import load_description

    return int(load_description(urdf, _select(cfg, "robot.ee_link")[1]).n_joints)


class _Grid:
    """The sample grid of a run: T, duration and the last sample time, for event-time checks."""

    def __init__(self, sample_time: float, duration: float, duration_key: str):
        self.T, self.duration, self.duration_key = sample_time, duration, duration_key
        self.n = n_samples(duration, sample_time)
        self.last = round((self.n - 1) * sample_time, 12)

    def time_allowed(self) -> str:
        return (f"[0, {self.duration_key}={self.duration:g}) s, at most the last sample "
                f"{self.last:g} s (T={self.T:g} s)")

    def event_time(self, key: str, t: Any, errors: list[str], required: bool = True) -> None:
        if t is None and not required:
            return
        if not (_num(t) and t >= 0 and next_sample_time(float(t), self.T) <= self.last + GRID_TOL):
            errors.append(_bad(key, t, self.time_allowed()))

    def window(self, key: str, w: Any, errors: list[str], allow_first: bool) -> None:
        ok = _is_seq(w) and len(w) == 2 and all(_num(x) for x in w) and 0 <= w[0] < w[1]
        if not ok:
            errors.append(_bad(key, w, "[start, end) with 0 <= start < end, s"))
            return
        a, b = float(w[0]), float(w[1])
        first = next_sample_time(a, self.T)
        if a >= self.duration:
            errors.append(_bad(key, w, f"start < {self.duration_key}={self.duration:g} s"))
        elif not (first < b - GRID_TOL and first <= self.last + GRID_TOL):
            errors.append(_bad(key, w, f"a window that contains a sample k*T (T={self.T:g} s); "
                                       f"the first sample after {a:g} s is {first:g} s"))
        elif not allow_first and a <= GRID_TOL:
            errors.append(_bad(key, w, "start > 0: sample 0 must be measured (there is no earlier "
                                       "estimate to hold)"))


def _check_event_dict(key: str, value: Any, grid: _Grid, n: int | None, errors: list[str]) -> dict[str, Any] | None:
    """A {time, joint|link, ...} event: a mapping with known keys and a time on the run's grid."""
    if value is None:
        return None
    known = EVENT_KEYS[key]
    if not _is_map(value):
        errors.append(_bad(key, value, "{" + ", ".join(f"{k}: ..." for k in known) + "}"))
        return None
    unknown = [k for k in value if k not in known]
    if unknown:
        errors.append(f"{key}: unknown key(s) {unknown}: allowed {list(known)}")
    grid.event_time(f"{key}.time", value.get("time"), errors, required=key != "scenario.mass_change")
    index_key = "link" if key == "scenario.mass_change" else "joint"
    idx = value.get(index_key, 4 if key == "scenario.mass_change" else 1)
    if n is not None and not (_int(idx) and 1 <= idx <= n):
        errors.append(_bad(f"{key}.{index_key}", idx, f"an integer in 1..{n} (the robot's {n} "
                                                      f"{'links' if index_key == 'link' else 'joints'})"))
    return dict(value)


def _per_joint_length(cfg: DictConfig, key: str, n: int, errors: list[str]) -> None:
    present, value = _select(cfg, key)
    if present and _is_seq(value) and len(value) != n:
        errors.append(_bad(key, value, f"a scalar or {n} values (one per joint of the robot)"))


def _check_angles(key: str, value: Any, n: int | None, errors: list[str]) -> None:
    if value is None:
        return
    if not (_is_seq(value) and (n is None or len(value) == n) and all(_num(x) for x in value)):
        errors.append(_bad(key, value, f"{n if n is not None else 'n'} finite angles, rad (one per joint)"))


def _check_scenario(cfg: DictConfig, n: int | None, T: float | None, errors: list[str]) -> None:
    def get(key: str) -> Any:
        return _select(cfg, key)[1]

    duration = get("scenario.duration")
    if not (_num(duration) and duration > 0):
        return  # reported by the rules
    if T is not None and duration < T - GRID_TOL:
        errors.append(_bad("scenario.duration", duration, f">= sample_time={T:g} s (at least one sample)"))
        return
    for name, box in (get("scenario.boxes") or {}).items():
        side = box.get("side") if _is_map(box) else None
        sides: list[Any] = list(side) if _is_seq(side) else [side]  # type: ignore[arg-type]
        if not (sides and all(_num(s) and s > 0 for s in sides)):
            errors.append(_bad(f"scenario.boxes.{name}.side", side, "> 0 m"))
    grid = _Grid(T, float(duration), "scenario.duration") if T is not None else None
    for name, sph in (get("scenario.spheres") or {}).items():
        r = sph.get("radius", 0.1)
        if not (_num(r) and r > 0):
            errors.append(_bad(f"scenario.spheres.{name}.radius", r, "> 0 m"))
        t_app = sph.get("appear_at", 0.0)
        if grid is not None:
            grid.event_time(f"scenario.spheres.{name}.appear_at", t_app, errors)
    _check_angles("scenario.theta0", get("scenario.theta0"), n, errors)
    if grid is None:
        return
    mc = _check_event_dict("scenario.mass_change", get("scenario.mass_change"), grid, n, errors)
    if mc is not None and "delta" in mc and not _num(mc["delta"]):
        errors.append(_bad("scenario.mass_change.delta", mc["delta"], "a finite number of kg"))
    faults = get("scenario.faults")
    if faults is None:
        return
    if not _is_map(faults):
        errors.append(_bad("scenario.faults", faults, "a mapping of fault settings (see the README)"))
        return
    unknown = [k for k in faults if k not in FAULT_KEYS]
    if unknown:
        errors.append(f"scenario.faults: unknown key(s) {unknown}: allowed {list(FAULT_KEYS)}")
    for key, allow_first in (("joint_dropout", False), ("obstacle_dropout", True)):
        windows = faults.get(key)
        if windows is None:
            continue
        if not _is_seq(windows):
            errors.append(_bad(f"scenario.faults.{key}", windows, "a list of [start, end) windows, s"))
            continue
        for i, w in enumerate(windows):
            grid.window(f"scenario.faults.{key}[{i}]", w, errors, allow_first)
    gl = _check_event_dict("scenario.faults.motor_gain_loss", faults.get("motor_gain_loss"), grid, n, errors)
    if gl is not None and not (_num(gl.get("factor", 0.5)) and gl.get("factor", 0.5) >= 0):
        errors.append(_bad("scenario.faults.motor_gain_loss.factor", gl.get("factor"), ">= 0 (a gain factor)"))
    sp = _check_event_dict("scenario.faults.joint_spike", faults.get("joint_spike"), grid, n, errors)
    if sp is not None and not _num(sp.get("value", 1.0e3)):
        errors.append(_bad("scenario.faults.joint_spike.value", sp.get("value"), "a finite number of rad"))
    times = faults.get("solver_fault_at")
    if times is not None:
        if not _is_seq(times):
            errors.append(_bad("scenario.faults.solver_fault_at", times,
                               f"a list of times, s, each in {grid.time_allowed()}"))
        else:
            for i, t in enumerate(times):
                grid.event_time(f"scenario.faults.solver_fault_at[{i}]", t, errors)


def _check_open_loop(cfg: DictConfig, n: int | None, T: float | None, errors: list[str]) -> None:
    duration = _select(cfg, "duration")[1]
    if T is not None and _num(duration) and 0 < duration < T - GRID_TOL:
        errors.append(_bad("duration", duration, f">= sample_time={T:g} s (at least one sample)"))
    _check_angles("plant.theta0", _select(cfg, "plant.theta0")[1], n, errors)


def _leaves(node: Any, prefix: str = "") -> Any:
    """(key path, value) of every leaf of a plain container (lists as ``key[i]``)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, f"{prefix}[{i}]")
    else:
        yield prefix, node


def _check_numbers(cfg: DictConfig, errors: list[str]) -> None:
    """Every number of the config (any key, any group, lists included) is finite and at most
    :data:`MAX_MAGNITUDE` in magnitude: ``nan`` and ``inf`` pass a ``> 0`` check, and a weight of
    1e308 overflows the cost. Keys already reported are not reported twice."""
    try:
        tree = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    except Exception:  # an interpolation that resolves only inside Hydra: check what is literal
        tree = OmegaConf.to_container(cfg, resolve=False, throw_on_missing=False)
    reported = {e.split("=", 1)[0].split(":", 1)[0] for e in errors}
    for key, value in _leaves({k: v for k, v in tree.items() if k != "hydra"}):  # type: ignore[union-attr]
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            continue
        if any(key == r or key.startswith((f"{r}.", f"{r}[")) for r in reported):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            errors.append(_bad(key, value, "a finite number"))
        elif abs(value) > MAX_MAGNITUDE:
            errors.append(_bad(key, value, f"a number of magnitude <= {MAX_MAGNITUDE:g} (a larger one overflows "
                                           "float64 in the cost's and the solver's products)"))


HYDRA_KEYS = ("_target_", "_partial_", "_recursive_", "_convert_", "_args_")


def _target_nodes(node: Any, prefix: str = "") -> Any:
    """(key path, node) of every config node with a ``_target_`` (the ``hydra`` node excluded)."""
    if _is_map(node):
        if "_target_" in node:
            yield prefix, node
        for k in node:
            if prefix == "" and k == "hydra":
                continue
            try:
                child = node[k]
            except Exception:  # an interpolation that resolves only inside Hydra
                continue
            yield from _target_nodes(child, f"{prefix}.{k}" if prefix else str(k))


def check_targets(cfg: DictConfig) -> None:
    """Every key of every ``_target_`` node (solver, model, cost terms, disturbance, robot,
    scenario, ...) is a parameter of its target: raise :class:`ConfigError` naming the key, its
    value and the parameters the target takes. Targets that take ``**kwargs``, and targets
    that cannot be located (Hydra reports those), are left to their call."""
    import inspect

    from hydra.utils import get_object

    errors = []
    for path, node in _target_nodes(cfg):
        try:
            target = get_object(str(node["_target_"]))
            params = inspect.signature(target).parameters
        except Exception:  # not locatable, or no signature: the call itself reports it
            continue
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            continue
        names = [n for n, p in params.items() if p.kind is not inspect.Parameter.VAR_POSITIONAL]
        for key in node:
            if key in HYDRA_KEYS or key in names:
                continue
            value = OmegaConf.select(node, key, default=None, throw_on_missing=False)
            shown = ", ".join(names[:24]) + (", ..." if len(names) > 24 else "")
            errors.append(f"{path}.{key}={_shown(value)!r} is invalid: unexpected keyword argument {key!r} of "
                          f"{node['_target_']}; allowed its parameters: {shown}")
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


def _positive_int(cfg: DictConfig, key: str, default: int) -> int | None:
    present, value = _select(cfg, key)
    if not present or value is None:
        return default
    return int(value) if _int(value) and value >= 1 else None


def _check_resources(cfg: DictConfig, n: int | None, T: float | None, errors: list[str]) -> None:
    """Upper bounds of the sizes that multiply into memory and time: ``mpc.horizon``,
    ``plant.substeps``, ``solver.multi_start`` against fixed caps, and the run's memory (time
    series, solver rows, plant nodes) against what this machine has available, which bounds
    ``campaign.robots`` and the duration. Each message gives what the value would need."""
    H = _positive_int(cfg, "mpc.horizon", 5)
    N_C = _positive_int(cfg, "mpc.control_horizon", 1) or 1
    sub = _positive_int(cfg, "plant.substeps", 10)
    S = _positive_int(cfg, "solver.multi_start", 1)
    robots = _positive_int(cfg, "campaign.robots", 1)
    shards = _positive_int(cfg, "campaign.shards", 1) or 1
    if None in (H, sub, S, robots):
        return  # a bad value reported by the rules (or by its constructor)
    assert H is not None and sub is not None and S is not None and robots is not None
    shown = {"H": H, "sub": sub, "S": S, "robots": robots}
    H, sub, S, robots = (min(x, 10**30) for x in (H, sub, S, robots))  # estimates only: floats stay finite
    nj = n or 6
    B = -(-robots // shards)
    factors = _select(cfg, "solver.damping_factors")[1]
    D = len(factors) if _is_seq(factors) and len(factors) else 1
    closed = cfg.get("job", "closed_loop") == "closed_loop"
    duration = _select(cfg, "scenario.duration" if closed else "duration")[1]
    K = n_samples(float(duration), T) if _num(duration) and T is not None and duration > 0 else 1
    series = 16.0 * B * K * (nj * (9 + H) + 24)                  # history and its saved copy, float64
    solver = 32.0 * B * S * D * H * nj * (N_C * nj + 16) + 8.0 * H * H  # rows' predictions, Jacobians, curvature
    plant = 32.0 * B * (sub + 1) * nj                            # angles, velocities at every RK4 node
    steps = float(B) * K * sub
    if H > MAX_HORIZON:
        errors.append(_bad("mpc.horizon", shown["H"],
                           f"an integer in 1..{MAX_HORIZON} (N_P, samples); N_P = {_g(shown['H'])} would need about "
                           f"{_bytes(solver)} for the solver's predictions and curvature, and time per sample in "
                           "proportion"))
    if sub > MAX_SUBSTEPS:
        errors.append(_bad("plant.substeps", shown["sub"],
                           f"an integer in 1..{MAX_SUBSTEPS} (RK4 steps per sample); {_g(shown['sub'])} would need "
                           f"about {_bytes(plant)} for the plant's nodes and {steps:.3g} RK4 steps in all (about "
                           f"{_duration(steps * 1e-5)} at 10 us each)"))
    if S > MAX_MULTI_START:
        errors.append(_bad("solver.multi_start", shown["S"],
                           f"an integer in 1..{MAX_MULTI_START} (starts per problem); {_g(shown['S'])} starts would "
                           f"need about {_bytes(solver)} for the solver's {B * S * D:.3g} rows"))
    if closed and (H > MAX_HORIZON or sub > MAX_SUBSTEPS or S > MAX_MULTI_START):
        return
    avail = available_memory()
    total = series + plant + (solver if closed else 0.0)
    if avail is None or total <= avail:
        return
    per_robot = total / B
    most = max(0, int(avail // per_robot)) * shards
    parts = f"time series {_bytes(series)}, solver {_bytes(solver if closed else 0)}, plant {_bytes(plant)}"
    need = f"about {_bytes(total)} of memory ({parts}); this machine has {_bytes(avail)} available"
    if robots > 1:
        per_shard = _g(-(-shown["robots"] // shards))
        errors.append(_bad("campaign.robots", shown["robots"],
                           f"at most {most} robots here ({per_shard} robots per shard would need {need}; "
                           "campaign.shards splits a campaign over processes)"))
    else:
        key = "scenario.duration" if closed else "duration"
        errors.append(_bad(key, duration, f"a run that fits in memory: {K:g} samples would need {need}"))


def validate_config(cfg: DictConfig, n_joints: int | None = None) -> None:
    """Raise :class:`ConfigError` listing every bad key of ``cfg`` (one line each).

    ``n_joints``: the robot's joint count; None reads it from the robot's description
    (``robot.urdf``), which raises the robot's own error for a bad URDF or end-effector link.
    """
    errors: list[str] = []
    for key, pred, allowed in RULES:
        present, value = _select(cfg, key)
        if not present or value is None:
            continue
        if key.startswith("scenario.") and families.has_distributions(value):
            continue  # checked by families.check, and each robot's draw by check_scenario_draw
        if not pred(value):
            errors.append(_bad(key, value, allowed + _number_note(value)))

    def get(key: str) -> Any:
        return _select(cfg, key)[1]

    n_p, n_c = get("mpc.horizon"), get("mpc.control_horizon")
    if n_c is not None and _int(n_p) and n_p >= 1 and not (_int(n_c) and 1 <= n_c <= n_p):
        errors.append(f"mpc.control_horizon={n_c!r} is invalid: allowed an integer with 1 <= N_C <= N_P "
                      f"(mpc.horizon={n_p})")
    for lo, hi in (("cost.terms.tracking.d_min", "cost.terms.tracking.d_max"),
                   ("cost.terms.obstacle.d_min", "cost.terms.obstacle.d_max")):
        a, b = get(lo), get(hi)
        if a is not None and b is not None and _num(a) and not (_num(b) and b > a):
            errors.append(f"{hi}={b!r} is invalid: allowed > {lo}={a}")
    n = n_joints if n_joints is not None else _robot_joints(cfg)
    if n is not None:
        for key in ("adaptation.lam", "adaptation.eta"):
            _per_joint_length(cfg, key, n, errors)
    T = get("sample_time")
    T = float(T) if _num(T) and T > 0 else None
    _check_campaign(cfg, errors)
    _check_resources(cfg, n, T, errors)
    if cfg.get("job", "closed_loop") == "closed_loop":
        scenario = get("scenario")
        if scenario is not None and families.has_distributions(scenario):
            errors += families.check(scenario)  # the draws are checked robot by robot (check_scenario_draw)
        else:
            _check_scenario(cfg, n, T, errors)
    else:
        _check_open_loop(cfg, n, T, errors)
    _check_numbers(cfg, errors)
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


def _check_campaign(cfg: DictConfig, errors: list[str]) -> None:
    """The campaign's shard inside its shard count and robots, and a device that is there."""
    robots, shard, shards = (_select(cfg, f"campaign.{k}")[1] for k in ("robots", "shard", "shards"))
    if _int(shard) and _int(shards) and shards >= 1 and not 0 <= shard < shards:
        errors.append(_bad("campaign.shard", shard, f"an integer in 0..{shards - 1} (campaign.shards={shards})"))
    if _int(shards) and _int(robots) and robots >= 1 and shards > robots:
        errors.append(_bad("campaign.shards", shards, f"at most campaign.robots={robots} (each shard runs >= 1 robot)"))
    present, device = _select(cfg, "campaign.device")
    if present:
        err = device_error(device)
        if err:
            errors.append(_bad("campaign.device", device, err))


def device_error(device: Any) -> str | None:
    """Why ``device`` cannot run a campaign here (what is allowed), or None when it can."""
    import torch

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


def check_scenario_draw(cfg: DictConfig, scenario: Any, n_joints: int | None) -> list[str]:
    """The checks :func:`validate_config` makes of ``scenario.*``, for one robot's drawn scenario
    ``scenario`` (a plain mapping, no distributions left): one message per bad key."""
    node = {"job": "closed_loop", "sample_time": _select(cfg, "sample_time")[1], "scenario": scenario}
    errors: list[str] = []
    for key, pred, allowed in RULES:
        if not key.startswith("scenario."):
            continue
        present, value = _select(node, key)
        if present and value is not None and not pred(value):
            errors.append(_bad(key, value, allowed))
    T = node["sample_time"]
    _check_scenario(node, n_joints, float(T) if _num(T) and T > 0 else None, errors)  # type: ignore[arg-type]
    return errors


def robot_errors(messages: list[tuple[int, str]], robots: int) -> list[str]:
    """Per-robot messages (robot index, message) as the lines of one error: a message every one
    of the ``robots`` robots has is listed once without a robot; the others are listed for the
    first :data:`SHOWN_ROBOTS` robots that have them, then counted."""
    by_message: dict[str, list[int]] = {}
    for b, msg in messages:
        by_message.setdefault(msg, []).append(b)
    lines = [msg for msg, bs in by_message.items() if len(set(bs)) == robots and robots > 1]
    common = set(lines)
    rest = [(b, msg) for b, msg in messages if msg not in common]
    if robots == 1:
        return [msg for _, msg in rest]
    shown = sorted({b for b, _ in rest})[:SHOWN_ROBOTS]
    lines += [f"robot {b}: {msg}" for b, msg in rest if b in shown]
    more = len({b for b, _ in rest}) - len(shown)
    if more > 0:
        lines.append(f"... and {more} more robot(s) with invalid draws (robots are numbered from 0; each draw "
                     "comes from seed and the robot's number)")
    return lines


def snap_event_times(cfg: DictConfig) -> list[str]:
    """Move fault and event times that fall between samples to the next sample, in ``cfg``.

    The loop acts on the sample grid: a solver fault or a joint spike at 1.2 s with T = 0.5 s
    would never fire, and a mass change at 20.2 s happens at 20.5 s. After this the config says
    when each event happens. Call after :func:`validate_config`. Returns one note per moved time.
    """
    T = float(cfg.sample_time)
    scenario = _select(cfg, "scenario")[1]
    if not _is_map(scenario):
        return []
    return [f"{key}={old:g} s is between samples (T={T:g} s): moved to the next sample, {new:g} s"
            for key, old, new in snap_scenario_times(scenario, T)]


def snap_scenario_times(scenario: Any, sample_time: float) -> list[tuple[str, float, float]]:
    """Move the event times of the scenario config ``scenario`` (a mapping: ``cfg.scenario`` or
    one robot's draw) that fall between samples to the next sample, in place; returns (key, old
    time, new time) for each moved one. Distributions are left alone (their draws are snapped)."""
    T = float(sample_time)
    moved: list[tuple[str, float, float]] = []

    def snap(key: str, node: Any, field: Any) -> None:
        t = node[field]
        if not _num(t):
            return
        new = next_sample_time(float(t), T)
        if abs(new - float(t)) > GRID_TOL:
            node[field] = new
            moved.append((key, float(t), new))

    def sub(key: str) -> Any:
        node = scenario
        for part in key.split(".")[1:]:
            node = node.get(part) if _is_map(node) else None
        return node

    for name, sph in (sub("scenario.spheres") or {}).items():
        if _is_map(sph) and "appear_at" in sph:
            snap(f"scenario.spheres.{name}.appear_at", sph, "appear_at")
    for key in EVENT_KEYS:
        node = sub(key)
        if _is_map(node) and "time" in node:
            snap(f"{key}.time", node, "time")
    times = sub("scenario.faults.solver_fault_at")
    if _is_seq(times):
        for i in range(len(times)):
            snap(f"scenario.faults.solver_fault_at[{i}]", times, i)
    return moved


# --- the built world --------------------------------------------------------------------------


def _ee_and_jacobian(kinematics: Any, q: Any) -> tuple[Any, Any]:
    """End-effector positions (B, 3) m and their Jacobian (B, 3, n) at q (B, n) rad: for revolute
    joints column j is a_j × (p_ee − o_j) from the joint frames; forward differences otherwise."""
    import torch

    frames = kinematics.frames(q)
    axes, origins = getattr(frames, "axes", None), getattr(frames, "origins", None)
    if axes is not None and origins is not None:
        return frames.ee, torch.linalg.cross(axes, frames.ee[:, None] - origins, dim=-1).transpose(1, 2)
    n, h = q.shape[1], 1e-6
    eye = torch.eye(n, dtype=q.dtype)
    ee = kinematics.ee_position(torch.cat([q[None], q[None] + h * eye[:, None]], 0).reshape(-1, n))
    ee = ee.reshape(n + 1, -1, 3)
    return ee[0], ((ee[1:] - ee[0]) / h).permute(1, 2, 0)


def reach_distances(kinematics: Any, lower: Any, upper: Any, points: Any, q0: Any | None = None,
                    starts: int = 16, iterations: int = 30, seed: int = 0) -> Any:
    """Distance (P,) m from each point (P, 3) m to the nearest end-effector position the arm
    reaches with joint angles inside [lower, upper] (n,) rad.

    Damped least squares on the end-effector error from ``starts`` starting configurations per
    point (``q0`` (n,) and seeded uniform draws inside the limits), each step projected onto the
    limits; the best start counts. An upper bound of the true distance, tight once the iteration
    has converged (it stops early once every point is reached to 0.1 mm).
    """
    import torch

    pts = torch.as_tensor(points, dtype=torch.float64).reshape(-1, 3)
    lo = torch.as_tensor(lower, dtype=torch.float64)
    hi = torch.as_tensor(upper, dtype=torch.float64)
    n, P = lo.shape[0], pts.shape[0]
    g = torch.Generator().manual_seed(seed)
    q = lo + (hi - lo) * torch.rand(P, starts, n, generator=g, dtype=torch.float64)
    if q0 is not None:
        q[:, 0] = torch.as_tensor(q0, dtype=torch.float64).clamp(lo, hi)
    q = q.reshape(P * starts, n)
    target = pts.repeat_interleave(starts, 0)
    damping = 1e-4 * torch.eye(n, dtype=torch.float64)
    with torch.no_grad():
        for _ in range(iterations):
            ee, J = _ee_and_jacobian(kinematics, q)
            err = target - ee
            if bool((torch.linalg.vector_norm(err, dim=-1).reshape(P, starts).min(1).values < 1e-4).all()):
                break
            Jt = J.transpose(1, 2)
            dq = torch.linalg.solve(Jt @ J + damping, Jt @ err[..., None])[..., 0]
            q = torch.minimum(torch.maximum(q + dq.clamp(-0.5, 0.5), lo), hi)
        dist = torch.linalg.vector_norm(target - kinematics.ee_position(q), dim=-1)
    return dist.reshape(P, starts).min(1).values


def _capsule_radii(kinematics: Any, n_capsules: int) -> Any:
    import torch

    radii = getattr(kinematics, "capsule_radii", None)
    if radii is None:
        radii = torch.full((n_capsules,), float(kinematics.capsule_radius), dtype=torch.float64)
    return torch.as_tensor(radii, dtype=torch.float64)


def _capsule_link_names(kinematics: Any, description: Any, n_capsules: int) -> list[str]:
    links = getattr(kinematics, "capsule_links", None)
    names = list(description.link_names)
    if links is None:
        return names[:n_capsules] + [f"capsule {i}" for i in range(len(names), n_capsules)]
    return [names[int(i)] for i in links]


def _intersections_at_start(robot: Any, scenario: Any, theta0: Any) -> list[str]:
    """Obstacles (boxes, and spheres present at t = 0) that the arm's capsules penetrate at θ0."""
    import torch

    from nnmpc.geometry import link_obstacle_distances

    kin = robot.kinematics
    with torch.no_grad():
        seg = kin.capsule_segments(theta0[None])
        radii = _capsule_radii(kin, seg.shape[1])
        centers = torch.as_tensor(scenario.sphere_positions(0.0))[None] if scenario.sphere_list else None
        present = [s.appear_at <= GRID_TOL for s in scenario.sphere_list]
        s_radii = torch.as_tensor(scenario.sphere_radii()) if scenario.sphere_list else None
        if centers is not None:
            centers = torch.nan_to_num(centers, nan=1.0e6)
        bc, bh = scenario.box_arrays()
        box_c = torch.as_tensor(bc)[None] if len(bc) else None
        box_h = torch.as_tensor(bh) if len(bh) else None
        d = link_obstacle_distances(seg, radii, centers, s_radii, box_c, box_h)[0]  # (C, S + K)
    names = [f"scenario.spheres.{s.name}" for s in scenario.sphere_list] + [f"scenario.boxes.{n}"
                                                                           for n, _ in scenario.box_list]
    keep = present + [True] * len(scenario.box_list)
    links = _capsule_link_names(kin, robot.description, seg.shape[1])
    out = []
    for j, name in enumerate(names):
        if not keep[j]:
            continue
        depth, c = d[:, j].min(0)
        if float(depth) < 0:
            out.append(f"{name} intersects {links[int(c)]} of the arm at t = 0 (scenario.theta0="
                       f"{[round(float(x), 4) for x in theta0]}): {-100 * float(depth):.1f} cm deep; allowed "
                       "obstacles clear of the arm at the start (move the obstacle or change scenario.theta0)")
    return out


def _reach_checks(robot: Any, scenario: Any, cfg: DictConfig, theta0: Any) -> tuple[list[str], list[str]]:
    """(errors, warnings) for desired points the arm cannot reach."""
    import numpy as np

    T = float(cfg.sample_time)
    times = np.arange(n_samples(float(scenario.duration), T)) * T
    pts = np.asarray(scenario.reference_at(times), dtype=np.float64).reshape(-1, 3)
    _, first = np.unique(np.round(pts, 4), axis=0, return_index=True)
    first = np.sort(first)
    if len(first) > REACH_POINTS:  # a path: points spread along it (corners and edges alike)
        first = first[np.unique(np.linspace(0, len(first) - 1, REACH_POINTS).round().astype(int))]
    desc = robot.description
    dist = reach_distances(robot.kinematics, desc.lower, desc.upper, pts[first], theta0).numpy()
    far = dist > REACH_TOLERANCE_M
    if not far.any():
        return [], []
    worst = int(np.argmax(dist))
    p = [round(float(x), 3) for x in pts[first][worst]]
    t_worst = float(times[first][worst])
    kind = scenario.reference_kind
    uniq = first
    if kind == "point":
        msg = (f"scenario.reference.point={p} is out of reach: about {dist[worst]:.2f} m from the nearest point "
               "the end effector reaches within the joint limits; allowed points the arm can reach")
        return [msg], []
    what = f"{int(far.sum())} of {len(uniq)} desired points checked along it"
    detail = f"the farthest, {p} at t = {t_worst:g} s, is about {dist[worst]:.2f} m from the nearest reachable point"
    if kind == "rectangle":
        return [f"scenario.reference (rectangle): {what} are out of reach; {detail}; allowed a path the arm "
                "can reach"], []
    return [], [f"scenario.reference ({kind}): {what} are out of reach (the arm can only follow them); {detail}"]


def validate_world(cfg: DictConfig, robot: Any, scenario: Any | None) -> list[str]:
    """Check the built ``robot`` and ``scenario`` (None for ``job=open_loop``) against each other;
    raise :class:`ConfigError` listing every problem, else return warnings to log.

    Start angles (``scenario.theta0``, ``plant.theta0``) inside the joint limits; the mass
    change leaves every mass >= 0; no obstacle present at t = 0 intersects the arm at θ0; every
    desired point of a path (point, rectangle) within reach, a moving target's path warned about.
    """
    errors, warnings = _world_problems(cfg, robot, scenario, {})
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
    return warnings


def validate_worlds(cfg: DictConfig, robot: Any, scenarios: Any, robots: Any = None) -> list[str]:
    """:func:`validate_world` for each robot's scenario of a campaign (``robots``: their numbers,
    default 0, 1, ...): one :class:`ConfigError` naming the robots (:func:`robot_errors`), else
    the warnings (each once). Robots with the same reference share its reach check."""
    scenarios = list(scenarios)
    robots = list(range(len(scenarios))) if robots is None else list(robots)
    messages: list[tuple[int, str]] = []
    warnings: list[str] = []
    reach: dict[str, tuple[list[str], list[str]]] = {}
    for b, scenario in zip(robots, scenarios, strict=True):
        errors, warn = _world_problems(cfg, robot, scenario, reach)
        messages += [(b, e) for e in errors]
        warnings += [w for w in warn if w not in warnings]
    if messages:
        raise ConfigError("invalid config:\n  " + "\n  ".join(robot_errors(messages, len(scenarios))))
    return warnings


def _world_problems(cfg: DictConfig, robot: Any, scenario: Any | None,
                    reach: dict[str, tuple[list[str], list[str]]]) -> tuple[list[str], list[str]]:
    """(errors, warnings) of :func:`validate_world`; ``reach`` caches reach checks by reference."""
    import torch

    desc = robot.description
    lower, upper = desc.lower.tolist(), desc.upper.tolist()
    errors: list[str] = []
    warnings: list[str] = []
    key = "scenario.theta0" if scenario is not None else "plant.theta0"
    raw = scenario.theta0 if scenario is not None else cfg.plant.theta0
    theta0 = torch.tensor([float(x) for x in raw], dtype=torch.float64)
    for j, (v, lo, hi) in enumerate(zip(theta0.tolist(), lower, upper, strict=True)):
        if not lo <= v <= hi:
            errors.append(f"{key}[{j}]={v!r} is invalid: allowed [{lo:.4f}, {hi:.4f}] rad "
                          f"(the limits of {desc.joint_names[j]})")
    if scenario is not None:
        ev = scenario.mass_event
        if ev is not None:
            mass = float(robot.link_masses[ev.link - 1])
            if mass + ev.delta < 0:
                mkey = ("scenario.mass_delta" if cfg.scenario.get("mass_delta") is not None
                        else "scenario.mass_change.delta")
                errors.append(f"{mkey}={ev.delta!r} is invalid: link {ev.link} ({desc.link_names[ev.link - 1]}) has "
                              f"{mass:g} kg, so its mass would become {mass + ev.delta:g} kg; allowed >= {-mass:g} kg")
        if not errors:
            errors += _intersections_at_start(robot, scenario, theta0)
            ref = repr((scenario.reference_kind, getattr(scenario, "point", None), getattr(scenario, "corners", None),
                        dict(scenario.reference), scenario.duration))
            if ref not in reach:
                reach[ref] = _reach_checks(robot, scenario, cfg, theta0)
            reach_err, reach_warn = reach[ref]
            errors += reach_err
            warnings += reach_warn
    return errors, warnings


# --- pretraining ------------------------------------------------------------------------------


def _pair(pred: Callable[[Any], bool]) -> Callable[[Any], bool]:
    """[lo, hi] with lo <= hi, both satisfying pred."""
    return lambda x: _is_seq(x) and len(x) == 2 and all(pred(v) for v in x) and x[0] <= x[1]


def _one_of(*options: Any) -> Callable[[Any], bool]:
    return lambda x: x in options


PRETRAIN_RULES: list[Rule] = [
    ("sample_time", gt(0), "> 0 s"),
    ("seed", lambda x: _int(x) and 0 <= x <= MAX_SEED, f"an integer in 0..{MAX_SEED} (2**63 - 1)"),
    ("torch_threads", lambda x: _int(x) and 1 <= x <= max_threads(), f"an integer in 1..{max_threads()} (this "
     "machine's CPUs)"),
    ("plant.substeps", lambda x: _int(x) and 1 <= x <= MAX_SUBSTEPS, f"an integer in 1..{MAX_SUBSTEPS}"),
    ("model.hidden", int_ge(1), "an integer >= 1 (tanh units per joint net)"),
    ("model.target", _one_of("increment", "angle"), "one of increment, angle"),
    ("model.inputs", _one_of("auto", "paper", "paper+prev_voltage", "all", "all+prev"),
     "one of auto, paper, paper+prev_voltage, all, all+prev"),
    ("data.excitation", _one_of("auto", "open_loop", "feedback"), "one of auto, open_loop, feedback"),
    ("data.feedback.amplitude", _pair(lambda x: _num(x) and 0 < x <= 1), "[lo, hi] with 0 < lo <= hi <= 1 (of u_max)"),
    ("data.feedback.speed", _pair(gt(0)), "[lo, hi] with 0 < lo <= hi (of the velocity limit)"),
    ("data.feedback.bandwidth", _pair(lambda x: _num(x) and 0 < x <= 1), "[lo, hi] with 0 < lo <= hi <= 1 (omega*T)"),
    ("data.feedback.dwell", _pair(int_ge(0)), "[lo, hi] integers with 0 <= lo <= hi (samples)"),
    ("data.feedback.hold", _pair(int_ge(1)), "[lo, hi] integers with 1 <= lo <= hi (samples), or null"),
    ("data.feedback.spread", gt(0), "> 0 rad, or null (the whole band)"),
    ("model.dtype", _one_of("float32", "float64"), "one of float32, float64"),
    ("data.n_train", int_ge(1), "an integer >= 1 (trajectories)"),
    ("data.n_val", int_ge(1), "an integer >= 1 (trajectories)"),
    ("data.steps", int_ge(2), "an integer >= 2 (samples per trajectory)"),
    ("data.hold", _pair(int_ge(1)), "[lo, hi] integers with 1 <= lo <= hi (samples)"),
    ("data.amplitude", _pair(lambda x: _num(x) and 0 < x <= 1), "[lo, hi] with 0 < lo <= hi <= 1 (of u_max)"),
    ("data.walk_step", _pair(gt(0)), "[lo, hi] with 0 < lo <= hi"),
    ("data.switch_prob", _pair(lambda x: _num(x) and 0 <= x <= 1), "[lo, hi] with 0 <= lo <= hi <= 1"),
    ("data.init_fraction", lambda x: _num(x) and 0 <= x <= 1, "in [0, 1]"),
    ("data.init_speed", ge(0), ">= 0"),
    ("data.limit_margin", ge(0), ">= 0 rad"),
    ("data.lookahead", ge(0), ">= 0 samples"),
    ("train.iterations", int_ge(1), "an integer >= 1"),
    ("train.lr", gt(0), "> 0"),
    ("train.lr_final", gt(0), "> 0"),
    ("train.batch_size", int_ge(1), "an integer >= 1 (or null: full batch)"),
    ("train.lbfgs_iterations", int_ge(0), "an integer >= 0 (0: skip)"),
    ("train.multistep_iterations", int_ge(0), "an integer >= 0 (0: skip)"),
    ("train.multistep_lr", gt(0), "> 0"),
    ("train.multistep_horizon", int_ge(1), "an integer >= 1"),
    ("train.multistep_weight", ge(0), ">= 0"),
    ("train.multistep_lbfgs_iterations", int_ge(0), "an integer >= 0 (0: skip)"),
    ("train.log_every", int_ge(1), "an integer >= 1"),
    ("eval.horizon", int_ge(1), "an integer >= 1"),
]


def validate_pretrain_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` listing every bad key of a pretraining config (one line each)."""
    from pathlib import Path

    errors = []
    for key, pred, allowed in PRETRAIN_RULES:
        present, value = _select(cfg, key)
        if not present or value is None:
            continue
        if not pred(value):
            errors.append(_bad(key, value, allowed + _number_note(value)))
    kinds = _select(cfg, "data.kinds")[1]
    known = ("piecewise", "per_sample", "random_walk", "bang_bang", "dither")
    if isinstance(kinds, str):
        if kinds not in known:
            errors.append(_bad("data.kinds", kinds, f"one of {list(known)} or a mapping {{kind: share}}"))
    elif _is_map(kinds):
        unknown = [k for k in kinds if k not in known]
        shares = [v for k, v in kinds.items() if k in known]
        if unknown:
            errors.append(f"data.kinds: unknown kind(s) {unknown}: allowed {list(known)}")
        if not all(_num(v) and v >= 0 for v in shares) or not sum(float(v) for v in shares if _num(v)) > 0:
            errors.append(_bad("data.kinds", kinds, "shares >= 0 with a positive sum"))
    steps = _select(cfg, "data.steps")[1]
    horizons = [(_select(cfg, key)[1], key) for key in ("eval.horizon", "train.multistep_horizon")]
    horizons = [(h, key) for h, key in horizons if _int(h) and h >= 1]
    if _int(steps) and horizons and steps < max(horizons)[0] + 2:
        h, key = max(horizons)
        errors.append(f"data.steps={steps!r} is invalid: allowed >= {key} + 2 = {h + 2} (windows of "
                      f"{h} steps need two earlier samples)")
    _check_numbers(cfg, errors)
    out = _select(cfg, "output.checkpoint")[1]
    if out is not None and Path(str(out)).is_dir():
        errors.append(_bad("output.checkpoint", out, "a file path (it is a directory), or null"))
    if errors:
        raise ConfigError("invalid pretraining config:\n  " + "\n  ".join(errors))
