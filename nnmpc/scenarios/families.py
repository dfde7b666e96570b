"""Scenario families: scenario values drawn per robot from the run's seed (docs/model.md#campaigns).

Any numeric value of a scenario config, at any depth (inside lists, motions, obstacles, faults,
``mass_change``), may be a distribution instead of a number:

    {uniform: [lo, hi]}      lo <= hi, drawn uniformly in [lo, hi)
    {normal: [mean, std]}    std >= 0

For example ``scenario.mass_change.delta={uniform:[1,3]}`` on the command line, or in YAML
``theta0: [{uniform: [-0.1, 0.1]}, 0.6, -1.2, 0.6]``.

:func:`draw` gives robot b's scenario: the config with every distribution replaced by a number.
Each value has its own generator, seeded by (seed, b, the value's key), so that

- robot b's draw is the same in a campaign of 3 robots and of 1024, and whichever shard runs it
  (the union of the shards of a campaign is the unsharded campaign);
- adding a distribution to one key leaves every other key's draws as they were.

A single run is robot 0 of a campaign of one: ``seed`` changes it whenever its scenario holds a
distribution, and nothing else about it. The measurement noise of robot b has its own stream too
(:func:`generator` with the key ``measurement_noise``, see :class:`~nnmpc.scenarios.Scenario`).

Keys that must be the same for every robot (``duration``: the robots of a campaign run together;
``name``, ``seed``, ``_target_``) cannot be distributions; nor can integer keys (a link or joint
index), which reject a drawn float when the scenario is built.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["DISTRIBUTIONS", "NOT_DRAWN", "check", "draw", "generator", "has_distributions", "is_distribution",
           "plain"]

#: distribution name → what its two parameters are
DISTRIBUTIONS = {"uniform": "[lo, hi] with lo <= hi", "normal": "[mean, std] with std >= 0"}
#: top-level scenario keys that cannot be drawn (the same for every robot of a campaign)
NOT_DRAWN = ("duration", "name", "seed", "robot", "_target_")

_MASK64 = (1 << 64) - 1


def plain(node: Any) -> Any:
    """A config node (``DictConfig``/``ListConfig``, resolved) or nested mappings and sequences as
    plain dicts and lists."""
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    if isinstance(node, Mapping):
        return {k: plain(v) for k, v in node.items()}
    if isinstance(node, Sequence) and not isinstance(node, (str, bytes)):
        return [plain(v) for v in node]
    return node


def is_distribution(value: Any) -> bool:
    """True for a mapping with one key, a distribution's name (``uniform``, ``normal``)."""
    return isinstance(value, Mapping) and len(value) == 1 and next(iter(value)) in DISTRIBUTIONS


def has_distributions(node: Any) -> bool:
    """Whether any value of ``node`` (nested mappings and sequences) is a distribution."""
    if is_distribution(node):
        return True
    if isinstance(node, Mapping):
        return any(has_distributions(v) for v in node.values())
    if isinstance(node, Sequence) and not isinstance(node, (str, bytes)):
        return any(has_distributions(v) for v in node)
    return False


def generator(seed: int, robot: int, key: str) -> np.random.Generator:
    """The random generator of value ``key`` (e.g. ``scenario.theta0[1]``) of robot ``robot``,
    seeded by (seed, robot, key) alone."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & _MASK64, int(robot) & _MASK64,
                                                         zlib.crc32(key.encode())]))


def _is_finite_number(x: Any) -> bool:
    """``x`` is an int or float (not a bool) and finite."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x))


def _distribution_error(key: str, value: Mapping[str, Any]) -> str | None:
    name, params = next(iter(value.items()))
    ok = (isinstance(params, Sequence) and not isinstance(params, (str, bytes)) and len(params) == 2
          and all(_is_finite_number(p) for p in params))
    if ok and name == "uniform":
        ok = params[0] <= params[1]
    if ok and name == "normal":
        ok = params[1] >= 0
    if ok:
        return None
    return f"{key}={plain(value)!r} is invalid: allowed {{{name}: {DISTRIBUTIONS[name]}}} (finite numbers)"


def check(node: Any, key: str = "scenario") -> list[str]:
    """One message per malformed distribution in ``node`` (and per distribution at a key that
    cannot be drawn, :data:`NOT_DRAWN`); the messages name the key as the user types it."""
    errors: list[str] = []

    def walk(value: Any, path: str, top: str | None) -> None:
        if is_distribution(value):
            if top in NOT_DRAWN:
                errors.append(f"{path}={plain(value)!r} is invalid: {top} cannot be drawn (the same for every "
                              "robot of a campaign); allowed a number")
                return
            err = _distribution_error(path, value)
            if err:
                errors.append(err)
        elif isinstance(value, Mapping):
            for k, v in value.items():
                walk(v, f"{path}.{k}", str(k) if top is None else top)
        elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
            for i, v in enumerate(value):
                walk(v, f"{path}[{i}]", top)

    walk(plain(node), key, None)
    return errors


def draw(node: Any, seed: int, robot: int, key: str = "scenario") -> tuple[Any, dict[str, float]]:
    """Robot ``robot``'s draw of the config ``node``: a plain copy with every distribution
    replaced by a number, and the drawn values by key (``{"scenario.mass_change.delta": 2.31}``).

    Call :func:`check` first: a malformed distribution raises ``ValueError`` here."""
    drawn: dict[str, float] = {}

    def walk(value: Any, path: str) -> Any:
        if is_distribution(value):
            err = _distribution_error(path, value)
            if err:
                raise ValueError(err)
            name, (a, b) = next(iter(value.items()))
            rng = generator(seed, robot, path)
            x = float(rng.uniform(a, b) if name == "uniform" else rng.normal(a, b))
            drawn[path] = x
            return x
        if isinstance(value, Mapping):
            return {k: walk(v, f"{path}.{k}") for k, v in value.items()}
        if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
            return [walk(v, f"{path}[{i}]") for i, v in enumerate(value)]
        return value

    return walk(plain(node), key), drawn
