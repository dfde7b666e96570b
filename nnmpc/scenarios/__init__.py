"""Scenarios: reference paths, targets, obstacles, robot changes and faults (docs/model.md#scenarios)."""

from nnmpc.scenarios.scenario import MassChange, MovingSphere, Scenario, ScenarioConfigError

__all__ = ["MassChange", "MovingSphere", "Scenario", "ScenarioConfigError"]
