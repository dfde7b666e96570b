"""Validation before a run: every value against its meaning, the world against the robot.

Each key's range is stated once, where its class is: a constructor's or an option dataclass's
annotation (:mod:`nnmpc.params`), :class:`~nnmpc.runspec.RunSpec` for ``sample_time`` and the
horizons, :mod:`nnmpc.validation.run_keys` for the keys no constructor takes. This package reads a
composed config against those rules before anything is built, one :class:`ConfigError` with one
line per bad key (the key as the user typed it, the value, what is allowed):

- :func:`validate_config`: the config alone (and the robot's joint count, read from its
  description): the run's keys, every ``_target_`` node against its target's rules
  (:mod:`~nnmpc.validation.targets`), the event times on the sample grid
  (:mod:`nnmpc.scenarios.grid`), the sizes that multiply into memory and time
  (:mod:`~nnmpc.validation.resources`) and every number finite and at most 1e100;
- :func:`check_targets`: every key of a ``_target_`` node is a parameter of its target;
- :func:`snap_event_times`: event times between samples move to the next sample;
- :func:`validate_world`, :func:`validate_worlds`: the built robot and scenario together
  (:mod:`~nnmpc.validation.world`).

The runner also builds the controller once before anything is written (``nnmpc.runner.prepare``),
so a constructor's cross-key checks (``min_pairs`` <= ``window``) run then. A scenario family
(values that are distributions) is checked in two steps: :func:`validate_config` checks the
distributions, and each robot's draw is checked as a plain scenario
(:func:`nnmpc.scenarios.grid.check_scenario_draw`).
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from nnmpc.errors import ConfigError, robot_errors
from nnmpc.params import is_number
from nnmpc.robot import load_description
from nnmpc.scenarios import families
from nnmpc.scenarios.grid import check_scenario_draw, scenario_time_problems, snap_scenario_times
from nnmpc.validation.keys import is_map, value
from nnmpc.validation.resources import available_memory, max_threads, resource_problems
from nnmpc.validation.run_keys import run_key_problems
from nnmpc.validation.targets import check_targets, number_problems, target_problems
from nnmpc.validation.world import reach_distances, validate_world, validate_worlds

__all__ = ["ConfigError", "available_memory", "check_scenario_draw", "check_targets", "max_threads",
           "reach_distances", "robot_errors", "snap_event_times", "snap_scenario_times", "validate_config",
           "validate_world", "validate_worlds"]


def _robot_joints(cfg: DictConfig) -> int | None:
    """n from the robot's description (``robot.urdf``, ``robot.ee_link``), never a default."""
    urdf = value(cfg, "robot.urdf")
    if urdf is None:
        return None
    return int(load_description(urdf, value(cfg, "robot.ee_link")).n_joints)


def validate_config(cfg: DictConfig, n_joints: int | None = None) -> None:
    """Raise :class:`ConfigError` listing every bad key of ``cfg`` (one line each).

    ``n_joints``: the robot's joint count; None reads it from the robot's description
    (``robot.urdf``), which raises the robot's own error for a bad URDF or end-effector link.
    """
    n = n_joints if n_joints is not None else _robot_joints(cfg)
    closed = cfg.get("job", "closed_loop") == "closed_loop"
    errors = run_key_problems(cfg, n) + target_problems(cfg, n, ("profile",) if closed else ("scenario",))
    T = value(cfg, "sample_time")
    T = float(T) if is_number(T) and T > 0 else None
    errors += resource_problems(cfg, n, T)
    if closed:
        scenario = _plain(value(cfg, "scenario"))
        if scenario is not None and families.has_distributions(scenario):
            errors += families.check(scenario)  # the draws are checked robot by robot (check_scenario_draw)
        elif isinstance(scenario, dict):
            errors += scenario_time_problems(scenario, T)
    else:
        duration = value(cfg, "duration")
        if T is not None and is_number(duration) and 0 < duration < T - 1e-9:
            errors.append(f"duration={duration!r} is invalid: allowed >= sample_time={T:g} s (at least one sample)")
    errors += number_problems(cfg, errors)
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


def snap_event_times(cfg: DictConfig) -> list[str]:
    """Move fault and event times that fall between samples to the next sample, in ``cfg``.

    The loop acts on the sample grid: a solver fault or a joint spike at 1.2 s with T = 0.5 s
    would never fire, and a mass change at 20.2 s happens at 20.5 s. After this the config says
    when each event happens. Call after :func:`validate_config`. Returns one note per moved time.
    """
    T = float(cfg.sample_time)
    scenario = _plain(value(cfg, "scenario"))
    if not isinstance(scenario, dict):
        return []
    moved = snap_scenario_times(scenario, T)
    if moved:
        OmegaConf.update(cfg, "scenario", scenario, merge=False)
    return [f"{key}={old:g} s is between samples (T={T:g} s): moved to the next sample, {new:g} s"
            for key, old, new in moved]


def _plain(node: Any) -> Any:
    """A config node as plain containers (what the layers below the runner take)."""
    if is_map(node) or OmegaConf.is_list(node):
        try:
            return OmegaConf.to_container(node, resolve=True)
        except Exception:  # an interpolation that resolves only inside Hydra: what is literal
            return OmegaConf.to_container(node, resolve=False)
    return node
