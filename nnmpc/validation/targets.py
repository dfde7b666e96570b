"""Every ``_target_`` node of a config (solver, model, cost terms, adaptation, forecaster,
scenario, ...) against its target: each key a parameter of it (:func:`check_targets`), each value
inside the range its class states for it (:func:`target_problems`, the rules of
:mod:`nnmpc.params`), and every number of the config finite and at most
:data:`~nnmpc.params.MAX_MAGNITUDE` (:func:`number_problems`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from typing import Any

from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf

from nnmpc.errors import ConfigError
from nnmpc.params import MAX_MAGNITUDE, bad, plain, problems
from nnmpc.scenarios import families
from nnmpc.validation.keys import is_map, is_seq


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


def number_problems(cfg: DictConfig, errors: list[str]) -> list[str]:
    """Every number of the config (any key, any group, lists included) is finite and at most
    :data:`MAX_MAGNITUDE` in magnitude: ``nan`` and ``inf`` pass a ``> 0`` check, and a weight of
    1e308 overflows the cost. Keys already in ``errors`` are not reported twice."""
    out: list[str] = []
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
            out.append(bad(key, value, "a finite number"))
        elif abs(value) > MAX_MAGNITUDE:
            out.append(bad(key, value, f"a number of magnitude <= {MAX_MAGNITUDE:g} (a larger one overflows "
                                           "float64 in the cost's and the solver's products)"))
    return out


HYDRA_KEYS = ("_target_", "_partial_", "_recursive_", "_convert_", "_args_")


def _target_nodes(node: Any, prefix: str = "") -> Any:
    """(key path, node) of every config node with a ``_target_`` (the ``hydra`` node excluded)."""
    if is_map(node):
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


def _signature_names(fn: Any) -> list[str] | None:
    """The named parameters of ``fn`` (None when it takes ``**kwargs``)."""
    params = inspect.signature(fn).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    return [n for n, p in params.items() if p.kind is not inspect.Parameter.VAR_POSITIONAL]


def parameter_names(target: Any) -> list[str] | None:
    """The keys a target takes (None: any). A class with an ``Options`` dataclass takes the
    named parameters of its constructor (the first in its bases that names them) and the
    options' fields."""
    options = getattr(target, "Options", None) if isinstance(target, type) else None
    if options is None or not dataclasses.is_dataclass(options):
        return _signature_names(target)
    for cls in target.__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters
        named = [n for n, p in params.items() if n != "self" and p.kind not in
                 (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)]
        if named:
            return named + [f.name for f in dataclasses.fields(options)]
    return None


def _target_of(node: Any) -> Any:
    try:
        return get_object(str(node["_target_"]))
    except Exception:  # not locatable: Hydra reports it at the call
        return None


def check_targets(cfg: DictConfig) -> None:
    """Every key of every ``_target_`` node (solver, model, cost terms, disturbance, robot,
    scenario, ...) is a parameter of its target: raise :class:`ConfigError` naming the key, its
    value and the parameters the target takes. Targets that take ``**kwargs``, and targets
    that cannot be located (Hydra reports those), are left to their call."""
    errors = []
    for path, node in _target_nodes(cfg):
        target = _target_of(node)
        try:
            names = parameter_names(target) if target is not None else None
        except (TypeError, ValueError):  # no signature: the call itself reports it
            names = None
        if names is None:
            continue
        for key in node:
            if key in HYDRA_KEYS or key in names:
                continue
            value = OmegaConf.select(node, key, default=None, throw_on_missing=False)
            shown = ", ".join(names[:24]) + (", ..." if len(names) > 24 else "")
            errors.append(f"{path}.{key}={plain(value)!r} is invalid: unexpected keyword argument {key!r} of "
                          f"{node['_target_']}; allowed its parameters: {shown}")
    if errors:
        raise ConfigError("invalid config:\n  " + "\n  ".join(errors))


def target_problems(cfg: DictConfig, n_joints: int | None, unused: tuple[str, ...] = ()) -> list[str]:
    """Every value of every ``_target_`` node against the rule its target states for that
    parameter (:func:`nnmpc.params.rules_of`), named by its key path; ``n_joints``: the robot's
    joint count for per-joint values (None where unknown); ``unused``: top-level nodes the job
    does not build (an open loop's scenario). Values that are distributions (a scenario family)
    are left to :func:`nnmpc.scenarios.families.check` and each draw's check."""
    errors: list[str] = []
    for path, node in _target_nodes(cfg):
        if path.split(".", 1)[0] in unused:
            continue
        target = _target_of(node)
        if target is None:
            continue
        values = {}
        for key in node:
            if key in HYDRA_KEYS:
                continue
            try:
                value = OmegaConf.to_container(node[key], resolve=True) if is_map(node[key]) or is_seq(node[key]) \
                    else node[key]
            except Exception:  # an interpolation that resolves only inside Hydra
                continue
            if not families.has_distributions(value):
                values[key] = value
        errors += problems(target, values, f"{path}.", n_joints)
    return errors
