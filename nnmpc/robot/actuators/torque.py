"""An ideal torque source per joint: τ = g u, |u| ≤ u_max (the URDF's effort limit by default).

Friction is the joint's (``robot.friction``); an optional reflected rotor inertia (armature) adds
to M's diagonal, as in simulators' joint models (MuJoCo's ``armature``).

``gravity_compensation: true`` models a torque interface on top of the robot's own gravity
compensation (the Franka Panda's: libfranka's commanded torques exclude gravity, which the robot
adds from its model): the joint torque is u + G_nom(θ), with G_nom from the robot's nominal link
masses, so u = 0 holds the arm at rest and a payload or mass change acts as a load the
compensation does not know. The bound ±u_max applies to the command u.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from nnmpc.robot.actuators.base import Actuator
from nnmpc.robot.config import check_keys, per_joint
from nnmpc.robot.description import SerialChainDescription
from nnmpc.robot.errors import RobotConfigError


class TorqueSource(Actuator):
    """Joint torques τ (N m) commanded directly.

    Args:
        u_max: (n,) torque bounds, N m.
        armature: (n,) reflected rotor inertia at each joint, kg m² (0: none).
        gravity_compensation: the robot adds its nominal gravity torque to u (see the module).
    """

    input_name = "torque"
    input_unit = "N m"
    input_symbol = "τ"
    OPTIONS = ("u_max", "armature", "gravity_compensation")

    def __init__(self, u_max: list[float], armature: list[float], gravity_compensation: bool = False):
        n = len(u_max)
        super().__init__(u_max=u_max, input_gain=torch.ones(n), damping=torch.zeros(n), armature=armature)
        self.gravity_compensation = bool(gravity_compensation)

    @classmethod
    def from_config(cls, description: SerialChainDescription, key: str = "robot.actuator",
                    **options: Any) -> TorqueSource:
        """Options: ``u_max`` N m > 0 per joint (null or missing: the URDF's effort limits; a
        mapping may name only some joints), ``armature`` kg m² ≥ 0 (default 0),
        ``gravity_compensation`` true | false (default false)."""
        check_keys(options, cls.OPTIONS, key)
        names = description.joint_names
        effort = description.effort_limits.tolist()
        given = options.get("u_max")
        given_max = [None] * len(names) if given is None else per_joint(given, names, f"{key}.u_max", positive=True,
                                                                       partial=True)
        u_max = [float(e if u is None else u) for u, e in zip(given_max, effort, strict=True)]
        unbounded = [n for n, u in zip(names, u_max, strict=True) if not math.isfinite(u)]
        if unbounded:
            raise RobotConfigError(f"{key}.u_max: the URDF gives no effort limit for joint(s) {unbounded}; set one")
        armature = per_joint(options.get("armature", 0.0) or 0.0, names, f"{key}.armature", nonnegative=True)
        comp = options.get("gravity_compensation", False)
        if not isinstance(comp, bool):
            raise RobotConfigError(f"{key}.gravity_compensation: must be true or false, got {comp!r}")
        return cls(u_max, armature, comp)

    def constants(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": "torque", "u_max": self.u_max.tolist(), "armature": self.armature.tolist()}
        if self.gravity_compensation:  # absent when off: signatures of uncompensated arms stay as they were
            out["gravity_compensation"] = True
        return out
