"""Actuators: each one class over :class:`~nnmpc.robot.actuators.base.Actuator` and a config block.

``robot.actuator: {type: NAME, ...options}`` picks a class from :data:`ACTUATORS` by name, or by
a dotted class path (``type: mypackage.MyActuator``) for actuators defined outside nnmpc.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from nnmpc.robot.actuators.base import Actuator
from nnmpc.robot.actuators.dc_motor import DCMotor, MotorParameters
from nnmpc.robot.actuators.torque import TorqueSource
from nnmpc.robot.description import SerialChainDescription
from nnmpc.robot.errors import RobotConfigError

ACTUATORS: dict[str, type[Actuator]] = {"dc_motor": DCMotor, "torque": TorqueSource}

__all__ = ["ACTUATORS", "Actuator", "DCMotor", "MotorParameters", "TorqueSource", "build_actuator"]


def actuator_class(name: str, key: str = "robot.actuator.type") -> type[Actuator]:
    """The class registered as ``name``, or the class at a dotted path."""
    if name in ACTUATORS:
        return ACTUATORS[name]
    module, _, attr = str(name).rpartition(".")
    cls = None
    if module:
        try:
            cls = getattr(importlib.import_module(module), attr, None)
        except ImportError:
            cls = None
    if not (isinstance(cls, type) and issubclass(cls, Actuator)):
        raise RobotConfigError(f"{key}: {name!r} is not one of {sorted(ACTUATORS)} or the dotted path of an "
                               "Actuator subclass")
    return cls


def build_actuator(description: SerialChainDescription, spec: Mapping[str, Any],
                   key: str = "robot.actuator") -> Actuator:
    """The actuator of ``spec`` = ``{type: NAME, ...options}`` for the chain ``description``."""
    if not isinstance(spec, Mapping):
        raise RobotConfigError(f"{key}: expected a mapping with a type, got {spec!r}")
    options = dict(spec)
    name = options.pop("type", None)
    if name is None:
        raise RobotConfigError(f"{key}.type: missing; one of {sorted(ACTUATORS)}")
    return actuator_class(str(name), f"{key}.type").from_config(description, key=key, **options)
