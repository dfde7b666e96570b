"""Robot config values: per-joint expansion and the packaged robot configs (``conf/robot/*.yaml``).

A packaged robot (``paper4dof``, ``panda``, ``ur5``) is one YAML file in ``conf/robot``; it is
the single place its constants live. :func:`~nnmpc.robot.arm.build_robot` fills the keys a
caller leaves out from that file, so ``build_robot()`` is the paper's arm and
``build_robot("panda")`` the Panda, exactly as the Hydra group ``robot=NAME`` builds them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from nnmpc.robot.errors import RobotConfigError

ROBOT_CONF_DIR = Path(__file__).resolve().parents[2] / "conf" / "robot"


def per_joint(value: Any, names: Sequence[str], key: str, *, positive: bool = False, nonnegative: bool = False,
              nonzero: bool = False, partial: bool = False, allow_inf: bool = False) -> list[Any]:
    """Expand a scalar, a list of n values or a {joint_name: value} mapping into n floats.

    Args:
        names: the n joint (or link) names, in order.
        key: the config key, named in every error (e.g. ``robot.actuator.R_a``).
        positive, nonnegative, nonzero: value checks.
        partial: a mapping may name only some joints; the others come back as None.
        allow_inf: accept ±inf.

    Raises:
        RobotConfigError: wrong count, unknown or missing names, non-numbers, failed checks.
    """
    n = len(names)
    out: list[Any]
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise RobotConfigError(f"{key}: unknown name(s) {unknown}; known: {list(names)}")
        missing = [j for j in names if j not in value]
        if missing and not partial:
            raise RobotConfigError(f"{key}: missing value(s) for {missing}")
        out = [value.get(j) for j in names]
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out = [value] * n
    elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        out = list(value)
        if len(out) != n:
            raise RobotConfigError(f"{key}: expected {n} values (one per joint: {list(names)}), got {len(out)}")
    else:
        raise RobotConfigError(f"{key}: expected a number, a list of {n} or a mapping by name, got {value!r}")
    for i, (name, v) in enumerate(zip(names, out, strict=True)):
        if v is None and partial:
            continue
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise RobotConfigError(f"{key}: value for {name} must be a number, got {v!r}")
        v = float(v)
        out[i] = v
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise RobotConfigError(f"{key}: value for {name} must be finite, got {v}")
        if positive and not v > 0:
            raise RobotConfigError(f"{key}: value for {name} must be > 0, got {v}")
        if nonnegative and not v >= 0:
            raise RobotConfigError(f"{key}: value for {name} must be >= 0, got {v}")
        if nonzero and v == 0:
            raise RobotConfigError(f"{key}: value for {name} must be non-zero, got {v}")
    return out


def check_keys(options: Mapping[str, Any], known: Sequence[str], key: str) -> None:
    """Refuse keys outside ``known``, naming them and the allowed ones."""
    unknown = sorted(k for k in options if k not in known)
    if unknown:
        raise RobotConfigError(f"{key}: unknown key(s) {unknown}; known: {sorted(known)}")


def to_plain(value: Any) -> Any:
    """OmegaConf containers (as Hydra passes them) → plain dicts and lists; others unchanged."""
    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return value


def packaged_robot_config(name: str | Path) -> dict[str, Any] | None:
    """The keys of ``conf/robot/NAME.yaml`` (without ``_target_``) when NAME is a robot config
    whose ``urdf`` is NAME itself (a packaged robot); None otherwise."""
    path = ROBOT_CONF_DIR / f"{name}.yaml"
    if "/" in str(name) or not path.is_file():
        return None
    cfg = to_plain(OmegaConf.load(path))
    if not isinstance(cfg, dict) or str(cfg.get("urdf")) != str(name):
        return None
    cfg.pop("_target_", None)
    return cfg
