"""The range of a config key, stated once beside the parameter it belongs to.

A parameter carries its rule in its annotation, ``max_iter: Annotated[int, int_ge(0)] = 4``, in
a constructor's signature or in an option dataclass's field. The same rule serves both places
a value can come from:

- the constructor checks its arguments (:func:`checked` on ``__init__``, :func:`check_fields`
  in a dataclass's ``__post_init__``): one :class:`ValueError` listing every bad argument;
- the runner checks a config before anything is built or written
  (:func:`nnmpc.validation.targets.target_problems`: every key of a ``_target_`` node against
  its target's rules, the message naming the key path as the user typed it,
  ``solver.max_iter=-1 is invalid: allowed an integer >= 0``).

A rule skips ``None`` (null selects a parameter's documented fallback). A target's rules are
those of its signature and, where it has one, of its ``Options`` dataclass (the keyword
arguments it groups).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

__all__ = ["ANGLES", "MAX_MAGNITUDE", "Annotated", "Rule", "above", "bad", "block", "check_fields", "checked",
           "defaults_of", "finite", "ge", "gt", "int_ge", "interval", "is_int", "is_number", "number_note", "one_of",
           "options_from", "pair", "per_joint", "plain", "problems", "raise_problems", "rules_of"]

MAX_MAGNITUDE = 1.0e100
"""The largest magnitude of a number in a config: a larger one overflows float64 in the
products the cost and the solver form (a weight times a squared residual times a curvature);
a weight of 1e308 turns every cost into inf and every input into 0."""

F = TypeVar("F", bound=Callable[..., Any])


def is_number(x: Any) -> bool:
    """A finite number of magnitude at most :data:`MAX_MAGNITUDE` (NaN fails every comparison)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and -MAX_MAGNITUDE <= x <= MAX_MAGNITUDE


def is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def number_note(x: Any) -> str:
    """Why a number fails every range: not finite, or too large (empty for other values)."""
    if isinstance(x, float) and not math.isfinite(x):
        return " (a finite number)"
    if isinstance(x, (int, float)) and not isinstance(x, bool) and abs(x) > MAX_MAGNITUDE:
        return f" (a number of magnitude <= {MAX_MAGNITUDE:g})"
    return ""


def plain(value: Any) -> Any:
    """A config container as plain Python (for messages)."""
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return [plain(v) for v in value]
    return value


def bad(key: str, value: Any, allowed: str) -> str:
    """The one-line message of a bad value: ``key=value is invalid: allowed ...``."""
    return f"{key}={plain(value)!r} is invalid: allowed {allowed}"


@dataclass(frozen=True)
class Rule:
    """What one key allows: ``test`` on its value, described by ``allowed``.

    per_joint: a scalar, a list (one per joint: length n where the robot's n is known) or a
        ``{joint: value}`` map, each value passing ``test``.
    relative: the name of a sibling parameter ``test`` compares with (``test(value, other)``);
        ``{other}`` in ``allowed`` is replaced by ``KEY=VALUE`` of the sibling.
    sized: ``test(value, n)`` with the robot's joint count n (None where unknown); ``{n}`` in
        ``allowed`` is replaced by n (or ``n``).
    keys: the rules of a mapping's keys (a config block such as ``scenario.reference``).
    """

    test: Callable[..., bool]
    allowed: str
    per_joint: bool = False
    relative: str | None = None
    sized: bool = False
    keys: Mapping[str, Rule] | None = None

    def problem(self, value: Any, siblings: Mapping[str, Any], prefix: str = "",
                n_joints: int | None = None) -> str | None:
        """What is allowed when ``value`` breaks the rule (None when it keeps it)."""
        if value is None or self.keys is not None:
            return None
        if self.relative is not None:
            other = siblings.get(self.relative)
            if not is_number(other) or self.test(value, other):
                return None
            return self.allowed.replace("{other}", f"{prefix}{self.relative}={other}")
        if self.sized:
            return None if self.test(value, n_joints) else self.allowed.replace("{n}", str(n_joints or "n"))
        if not self.per_joint:
            return None if self.test(value) else self.allowed + number_note(value)
        if hasattr(value, "tolist") and hasattr(value, "reshape"):  # a tensor or an array
            value = value.reshape(-1).tolist()
        if isinstance(value, Mapping):
            values = list(value.values())
        elif isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
            values = list(value)
            if not values:
                return self.allowed
            if n_joints is not None and len(values) != n_joints:
                return f"a scalar or {n_joints} values (one per joint of the robot)"
        else:
            values = [value]
        for v in values:
            if not self.test(v):
                return self.allowed + number_note(v)
        return None


def per_joint(rule: Rule) -> Rule:
    """``rule`` for a per-joint value (a scalar, a list or a ``{joint: value}`` map)."""
    return dataclasses.replace(rule, per_joint=True)


def _with(text: str, note: str) -> str:
    return f"{text} {note}" if note else text


def gt(lo: float, note: str = "") -> Rule:
    """A finite number > lo (``note``: the unit or meaning)."""
    return Rule(lambda x: is_number(x) and x > lo, _with(f"> {lo:g}", note))


def ge(lo: float, note: str = "") -> Rule:
    """A finite number >= lo."""
    return Rule(lambda x: is_number(x) and x >= lo, _with(f">= {lo:g}", note))


def finite(note: str = "a finite number") -> Rule:
    """Any finite number."""
    return Rule(is_number, note)


def int_ge(lo: int, note: str = "") -> Rule:
    """An integer >= lo."""
    return Rule(lambda x: is_int(x) and x >= lo, _with(f"an integer >= {lo}", note))


def interval(lo: float, hi: float, allowed: str, lo_open: bool = True, hi_open: bool = True) -> Rule:
    """A finite number between lo and hi (each end open or closed)."""
    def test(x: Any) -> bool:
        return is_number(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    return Rule(test, allowed)


def one_of(*options: Any) -> Rule:
    """One of ``options``."""
    return Rule(lambda x: x in options, "one of " + ", ".join(str(o) for o in options))


def pair(rule: Rule, allowed: str) -> Rule:
    """[lo, hi] with lo <= hi, both keeping ``rule``."""
    def test(x: Any) -> bool:
        return (isinstance(x, Sequence) and not isinstance(x, (str, bytes)) and len(x) == 2
                and all(rule.test(v) for v in x) and x[0] <= x[1])
    return Rule(test, allowed)


def above(other: str) -> Rule:
    """A finite number > the sibling parameter ``other``."""
    return Rule(lambda x, o: is_number(x) and x > o, "> {other}", relative=other)


def _angles(x: Any, n: int | None) -> bool:
    return (isinstance(x, Sequence) and not isinstance(x, (str, bytes)) and (n is None or len(x) == n)
            and all(is_number(v) for v in x))


#: joint angles: n finite numbers, rad (``scenario.theta0``, ``plant.theta0``)
ANGLES = Rule(_angles, "{n} finite angles, rad (one per joint)", sized=True)


def block(**keys: Rule) -> Rule:
    """A mapping whose keys have these rules (the others are not checked here)."""
    return Rule(lambda x: True, "a mapping", keys=keys)


def _rules_in(annotations: Mapping[str, Any], namespace: Mapping[str, Any]) -> dict[str, Rule]:
    out = {}
    for name, ann in annotations.items():
        if isinstance(ann, str):
            if "Annotated" not in ann:
                continue
            try:
                ann = eval(ann, dict(namespace))  # noqa: S307 - the module's own annotation text
            except Exception:  # a name only known to type checkers: no rule there
                continue
        rule = next((m for m in getattr(ann, "__metadata__", ()) if isinstance(m, Rule)), None)
        if rule is not None:
            out[name] = rule
    return out


@functools.cache
def rules_of(target: Any) -> dict[str, Rule]:
    """The rules of a target's parameters (a class: its ``__init__`` and ``Options`` dataclass;
    a dataclass: its fields; a function: its signature), by parameter name."""
    out: dict[str, Rule] = {}
    if isinstance(target, type):
        options = getattr(target, "Options", None)
        if options is not None and options is not target:
            out.update(rules_of(options))
        if dataclasses.is_dataclass(target):
            for cls in reversed(target.__mro__):
                module = sys.modules.get(cls.__module__)
                out.update(_rules_in(cls.__dict__.get("__annotations__", {}), vars(module) if module else {}))
            return out
        fns = [cls.__dict__["__init__"] for cls in reversed(target.__mro__) if "__init__" in cls.__dict__]
    else:
        fns = [target]
    for fn in fns:
        fn = getattr(fn, "__wrapped__", fn)
        if callable(fn) and hasattr(fn, "__globals__"):
            out.update(_rules_in(getattr(fn, "__annotations__", {}), fn.__globals__))
    return out


def defaults_of(target: Any) -> dict[str, Any]:
    """The default of each of a target's parameters (its signature, the first in its bases that
    names parameters where it only forwards ``*args, **kwargs``, and its ``Options`` fields)."""
    out: dict[str, Any] = {}
    options = getattr(target, "Options", None) if isinstance(target, type) else None
    if options is not None and dataclasses.is_dataclass(options):
        for f in dataclasses.fields(options):
            if f.default is not dataclasses.MISSING:
                out[f.name] = f.default
    fns = [cls.__dict__["__init__"] for cls in target.__mro__ if "__init__" in cls.__dict__] \
        if isinstance(target, type) and not dataclasses.is_dataclass(target) else [target]
    for fn in fns:
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):
            return out
        named = {k: p for k, p in params.items() if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        if len(named) > (1 if fn is not target else 0):
            out.update({k: p.default for k, p in named.items() if p.default is not inspect.Parameter.empty})
            return out
    return out


def problems(target: Any, values: Mapping[str, Any], prefix: str = "", n_joints: int | None = None) -> list[str]:
    """One message per value of ``values`` (parameter → value) that breaks its rule in
    ``target``; keys are shown as ``prefix + name``."""
    rules = rules_of(target)
    siblings = {**defaults_of(target), **values} if any(r.relative for r in rules.values()) else values
    out = []
    for name, value in values.items():
        rule = rules.get(name)
        if rule is not None:
            out += _problems_of(rule, name, value, siblings, prefix, n_joints)
    return out


def _problems_of(rule: Rule, name: str, value: Any, siblings: Mapping[str, Any], prefix: str,
                 n_joints: int | None) -> list[str]:
    if rule.keys is not None:
        if not isinstance(value, Mapping):
            return []
        return [line for k, r in rule.keys.items() if k in value
                for line in _problems_of(r, k, value[k], value, f"{prefix}{name}.", n_joints)]
    allowed = rule.problem(value, siblings, prefix, n_joints)
    return [] if allowed is None else [bad(prefix + name, value, allowed)]


def raise_problems(lines: list[str], error: type[Exception] = ValueError) -> None:
    """One ``error`` of the messages ``lines`` (none: nothing)."""
    if lines:
        raise error("; ".join(lines))


def checked(prefix: str = "") -> Callable[[F], F]:
    """Check a constructor's (or function's) annotated arguments against their rules on every
    call, raising one :class:`ValueError` naming each bad one (``prefix``: the config node the
    arguments come from, ``solver.``)."""
    def wrap(fn: F) -> F:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def call(*args: Any, **kwargs: Any) -> Any:
            bound = sig.bind(*args, **kwargs)
            bound.apply_defaults()
            values = {k: v for k, v in bound.arguments.items() if k not in ("self", "cls")}
            raise_problems(problems(fn, values, prefix))
            return fn(*args, **kwargs)
        return call  # type: ignore[return-value]
    return wrap


def check_fields(obj: Any, prefix: str = "", error: type[Exception] = ValueError,
                 n_joints: int | None = None) -> None:
    """A dataclass instance's annotated fields against their rules (in ``__post_init__``)."""
    values = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    raise_problems(problems(type(obj), values, prefix, n_joints), error)


def options_from(options_cls: type, options: Any, values: Mapping[str, Any], prefix: str = "") -> Any:
    """An ``Options`` instance from an instance or from keyword ``values`` (not both); unknown
    keys raise a :class:`TypeError` naming them and the allowed ones."""
    if options is not None:
        if values:
            raise TypeError(f"pass options or keyword values, not both: {sorted(values)}")
        return options
    names = [f.name for f in dataclasses.fields(options_cls)]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise TypeError(f"unexpected keyword argument(s) {unknown}: allowed {', '.join(prefix + n for n in names)}")
    return options_cls(**values)
