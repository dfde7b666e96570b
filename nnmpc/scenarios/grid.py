"""Event times on the sample grid: the loop acts at t = k·T only, so every time a scenario names
(a sphere's appearance, the mass change, the faults) must fall inside the run, at or before its
last sample, and a time between samples moves to the next one (:func:`snap_scenario_times`).

The scenario's own keys (their ranges, the joint and link indices, the shapes of the fault
blocks) are checked by :class:`~nnmpc.scenarios.scenario.Scenario`; only what needs T is checked
here. :func:`check_scenario_draw` checks one robot's drawn scenario config with both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from nnmpc.params import bad, is_number, problems
from nnmpc.scenarios.scenario import Scenario

GRID_TOL = 1e-9
"""Times within this of a sample (s) are on it."""
#: the event blocks of a scenario ({time, ...}), by key
EVENT_KEYS = ("scenario.mass_change", "scenario.faults.motor_gain_loss", "scenario.faults.joint_spike")


def n_samples(duration: float, sample_time: float) -> int:
    """Samples of a run of ``duration`` s at period ``sample_time`` (k = 0 … n − 1)."""
    return int(math.floor(duration / sample_time + GRID_TOL))


def next_sample_time(t: float, sample_time: float) -> float:
    """The first sample time k·T at or after ``t`` (times within 1e-9 of a sample are on it)."""
    k = max(0, math.ceil(t / sample_time - GRID_TOL))
    return round(k * sample_time, 12)


class Grid:
    """The sample grid of a run: T, duration and the last sample time, for event-time checks."""

    def __init__(self, sample_time: float, duration: float, duration_key: str):
        self.T, self.duration, self.duration_key = sample_time, duration, duration_key
        self.n = n_samples(duration, sample_time)
        self.last = round((self.n - 1) * sample_time, 12)

    def time_allowed(self) -> str:
        return (f"[0, {self.duration_key}={self.duration:g}) s, at most the last sample "
                f"{self.last:g} s (T={self.T:g} s)")

    def event_time(self, key: str, t: Any, errors: list[str], required: bool = True) -> None:
        """A time at which something happens: inside the run, at or before its last sample."""
        if t is None and not required:
            return
        if not (is_number(t) and t >= 0 and next_sample_time(float(t), self.T) <= self.last + GRID_TOL):
            errors.append(bad(key, t, self.time_allowed()))

    def window(self, key: str, w: Any, errors: list[str], allow_first: bool) -> None:
        """A [start, end) window that contains a sample of the run (its form is the scenario's)."""
        if not (is_seq(w) and len(w) == 2 and all(is_number(x) for x in w) and 0 <= w[0] < w[1]):
            return
        a, b = float(w[0]), float(w[1])
        first = next_sample_time(a, self.T)
        if a >= self.duration:
            errors.append(bad(key, w, f"start < {self.duration_key}={self.duration:g} s"))
        elif not (first < b - GRID_TOL and first <= self.last + GRID_TOL):
            errors.append(bad(key, w, f"a window that contains a sample k*T (T={self.T:g} s); "
                                      f"the first sample after {a:g} s is {first:g} s"))
        elif not allow_first and a <= GRID_TOL:
            errors.append(bad(key, w, "start > 0: sample 0 must be measured (there is no earlier "
                                      "estimate to hold)"))


def is_map(x: Any) -> bool:
    return isinstance(x, Mapping)


def is_seq(x: Any) -> bool:
    return isinstance(x, Sequence) and not isinstance(x, (str, bytes))


def _sub(scenario: Any, key: str) -> Any:
    """The node ``key`` (``scenario.faults.joint_spike``) of a scenario mapping, None where absent."""
    node = scenario
    for part in key.split(".")[1:]:
        node = node.get(part) if is_map(node) else None
    return node


def scenario_time_problems(scenario: Any, T: float | None) -> list[str]:
    """The event times of the scenario config ``scenario`` (``cfg.scenario`` or one robot's draw)
    against the sample grid of period ``T``: one message per bad time."""
    errors: list[str] = []
    duration: Any = scenario.get("duration") if is_map(scenario) else None
    if T is None or not (is_number(duration) and duration > 0):
        return errors  # a bad T or duration is reported by its own rule
    if duration < T - GRID_TOL:
        return [bad("scenario.duration", duration, f">= sample_time={T:g} s (at least one sample)")]
    grid = Grid(T, float(duration), "scenario.duration")
    for name, sph in (scenario.get("spheres") or {}).items():
        if is_map(sph):
            grid.event_time(f"scenario.spheres.{name}.appear_at", sph.get("appear_at", 0.0), errors)
    for key in EVENT_KEYS:
        node = _sub(scenario, key)
        if is_map(node):
            grid.event_time(f"{key}.time", node.get("time"), errors, required=key != "scenario.mass_change")
    faults = scenario.get("faults")
    if not is_map(faults):
        return errors
    for key, allow_first in (("joint_dropout", False), ("obstacle_dropout", True)):
        windows = faults.get(key)
        for i, w in enumerate(windows if is_seq(windows) else []):
            grid.window(f"scenario.faults.{key}[{i}]", w, errors, allow_first)
    times = faults.get("solver_fault_at")
    for i, t in enumerate(times if is_seq(times) else []):
        grid.event_time(f"scenario.faults.solver_fault_at[{i}]", t, errors)
    return errors


def snap_scenario_times(scenario: Any, sample_time: float) -> list[tuple[str, float, float]]:
    """Move the event times of the scenario config ``scenario`` (a mapping: ``cfg.scenario`` or
    one robot's draw) that fall between samples to the next sample, in place; returns (key, old
    time, new time) for each moved one. Distributions are left alone (their draws are snapped)."""
    T = float(sample_time)
    moved: list[tuple[str, float, float]] = []

    def snap(key: str, node: Any, field: Any) -> None:
        t = node[field]
        if not is_number(t):
            return
        new = next_sample_time(float(t), T)
        if abs(new - float(t)) > GRID_TOL:
            node[field] = new
            moved.append((key, float(t), new))

    for name, sph in (_sub(scenario, "scenario.spheres") or {}).items():
        if is_map(sph) and "appear_at" in sph:
            snap(f"scenario.spheres.{name}.appear_at", sph, "appear_at")
    for key in EVENT_KEYS:
        node = _sub(scenario, key)
        if is_map(node) and "time" in node:
            snap(f"{key}.time", node, "time")
    times = _sub(scenario, "scenario.faults.solver_fault_at")
    if is_seq(times):
        for i in range(len(times)):
            snap(f"scenario.faults.solver_fault_at[{i}]", times, i)
    return moved


def check_scenario_draw(scenario: Mapping[str, Any], sample_time: float | None, n_joints: int | None) -> list[str]:
    """One robot's drawn scenario config (a plain mapping, no distributions left): its keys
    against :class:`~nnmpc.scenarios.scenario.Scenario`'s rules and its times against the grid
    of period ``sample_time``; one message per bad key."""
    values = {k: v for k, v in scenario.items() if k != "_target_"}
    return problems(Scenario, values, "scenario.", n_joints) + scenario_time_problems(scenario, sample_time)
