"""Config validation before anything is built: every numeric field against its meaning.

:func:`validate_config` walks a composed config and raises one :class:`ConfigError` whose
message has one line per bad key, naming the key, the value and the allowed range. Group
configs are checked only for the keys they have, so a custom solver or forecaster with other
options passes through to its own constructor's checks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

Rule = tuple[str, Callable[[Any], bool], str]


class ConfigError(ValueError):
    """A config value is out of range; the message names the key, the value and the range."""


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x))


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
    ("torch_threads", int_ge(1), "an integer >= 1"),
    ("seed", _int, "an integer"),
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
    ("solver.max_iter", int_ge(0), "an integer >= 0"),
    ("solver.tol", ge(0), ">= 0"),
    ("solver.gtol", ge(0), ">= 0"),
    ("solver.multi_start", int_ge(1), "an integer >= 1"),
    ("solver.ftol", gt(0), "> 0"),
    ("scenario.duration", gt(0), "> 0 s"),
    ("scenario.capture_radius", gt(0), "> 0 m"),
    ("scenario.capture_hold", ge(0), ">= 0 s"),
    ("scenario.reference.speed", gt(0), "> 0 m/s"),
    ("scenario.reference.hold", ge(0), ">= 0 s"),
    ("scenario.reference.laps", gt(0), "> 0"),
    ("scenario.mass_delta", _num, "a finite number of kg (or null)"),
    ("scenario.faults.joint_noise_std", ge(0), ">= 0 rad"),
    ("disturbance.weights", lambda x: x in ("prior", "posterior"), "one of prior, posterior"),
    ("disturbance.filter", lambda x: _num(x) and 0 <= x < 1, "in [0, 1)"),
    ("disturbance.noise_scale", lambda x: x is None or (_num(x) and x > 0), "> 0 (or null: off)"),
    ("disturbance.window", int_ge(3), "an integer >= 3"),
    ("controller.max_error", gt(0), "> 0 rad"),
    ("controller.measurement_gate", gt(0), "> 0 rad"),
    ("controller.max_rejections", int_ge(0), "an integer >= 0"),
    ("snapshot_every", int_ge(1), "an integer >= 1 (samples)"),
    ("snapshot_seconds", gt(0), "> 0 s"),
    ("logger.trace_length", int_ge(2), "an integer >= 2"),
    ("logger.flush_every", int_ge(1), "an integer >= 1"),
]


def _select(cfg: DictConfig, key: str) -> tuple[bool, Any]:
    sentinel = object()
    value = OmegaConf.select(cfg, key, default=sentinel, throw_on_missing=False)
    return value is not sentinel, value


def _windows_inside(key: str, windows: Any, duration: float) -> list[str]:
    errors = []
    for i, w in enumerate(windows or []):
        ok = isinstance(w, (ListConfig, list, tuple)) and len(w) == 2 and all(_num(x) for x in w) and 0 <= w[0] < w[1]
        if not ok:
            errors.append(f"{key}[{i}]={list(w) if isinstance(w, ListConfig) else w!r} is invalid: allowed "
                          "[start, end) with 0 <= start < end, s")
        elif w[0] >= duration:
            errors.append(f"{key}[{i}]={list(w)} is invalid: allowed start < scenario.duration={duration} s")
    return errors


def validate_config(cfg: DictConfig, n_joints: int = 4) -> None:
    """Raise :class:`ConfigError` listing every bad key of ``cfg`` (one line each)."""
    errors: list[str] = []
    for key, pred, allowed in RULES:
        present, value = _select(cfg, key)
        if not present or value is None:
            continue
        if not pred(value):
            shown = OmegaConf.to_container(value) if isinstance(value, (DictConfig, ListConfig)) else value
            errors.append(f"{key}={shown!r} is invalid: allowed {allowed}")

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
    duration = get("scenario.duration")
    if _num(duration) and duration > 0 and cfg.get("job", "closed_loop") == "closed_loop":
        for name, box in (get("scenario.boxes") or {}).items():
            side = box.get("side")
            sides = list(side) if isinstance(side, ListConfig) else [side]
            if not (sides and all(_num(s) and s > 0 for s in sides)):
                errors.append(f"scenario.boxes.{name}.side={side!r} is invalid: allowed > 0 m")
        for name, sph in (get("scenario.spheres") or {}).items():
            r = sph.get("radius", 0.1)
            if not (_num(r) and r > 0):
                errors.append(f"scenario.spheres.{name}.radius={r!r} is invalid: allowed > 0 m")
            t_app = sph.get("appear_at", 0.0)
            if not (_num(t_app) and 0 <= t_app < duration):
                errors.append(f"scenario.spheres.{name}.appear_at={t_app!r} is invalid: allowed [0, "
                              f"scenario.duration={duration}) s")
        mc = get("scenario.mass_change")
        if mc is not None:
            t_mc, link = mc.get("time", 20.0), mc.get("link", 4)
            if not (_num(t_mc) and 0 <= t_mc < duration):
                errors.append(f"scenario.mass_change.time={t_mc!r} is invalid: allowed [0, "
                              f"scenario.duration={duration}) s")
            if not (_int(link) and 1 <= link <= n_joints):
                errors.append(f"scenario.mass_change.link={link!r} is invalid: allowed an integer in 1..{n_joints}")
        faults = get("scenario.faults") or {}
        errors += _windows_inside("scenario.faults.joint_dropout", faults.get("joint_dropout"), duration)
        errors += _windows_inside("scenario.faults.obstacle_dropout", faults.get("obstacle_dropout"), duration)
        gl = faults.get("motor_gain_loss")
        if gl is not None:
            t_gl, joint, factor = gl.get("time"), gl.get("joint"), gl.get("factor", 0.5)
            if not (_num(t_gl) and 0 <= t_gl < duration):
                errors.append(f"scenario.faults.motor_gain_loss.time={t_gl!r} is invalid: allowed [0, "
                              f"scenario.duration={duration}) s")
            if not (_int(joint) and 1 <= joint <= n_joints):
                errors.append(f"scenario.faults.motor_gain_loss.joint={joint!r} is invalid: allowed 1..{n_joints}")
            if not (_num(factor) and factor >= 0):
                errors.append(f"scenario.faults.motor_gain_loss.factor={factor!r} is invalid: allowed >= 0")
        theta0 = get("scenario.theta0")
        if theta0 is not None and not (len(theta0) == n_joints and all(_num(x) for x in theta0)):
            errors.append(f"scenario.theta0={list(theta0)!r} is invalid: allowed {n_joints} finite angles, rad")
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
