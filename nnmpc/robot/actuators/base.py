"""The actuator contract: what turns the input u into joint torque (docs/model.md#actuators).

Every actuator nnmpc models is linear in its input and in the joint speed, with a reflected
rotor inertia: at joint i

    (M(θ) + diag(J)) θ̈ + C(θ, θ̇) + G(θ) + D(θ̇) = k ⊙ g ⊙ u − b ⊙ θ̇,        |u_i| ≤ u_max,i

with J the ``armature`` (kg m²), k the ``input_gain`` (N m per unit of u), g a per-instance
gain factor (1 nominal; scenario faults scale it), b the actuator's ``damping`` (N m s/rad)
and D the joint friction (:class:`~nnmpc.robot.friction.JointFriction`). The DC motor of eq.
[12] and the ideal torque source are both of this form; so the torch and pinocchio plants can
share one description of any actuator.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import torch
from torch import nn

from nnmpc.robot.description import SerialChainDescription


class Actuator(nn.Module, ABC):
    """Per-joint actuator constants as float64 (n,) buffers ``u_max``, ``input_gain``,
    ``damping``, ``armature``; subclasses set them and say what the input is."""

    input_name: ClassVar[str]
    input_unit: ClassVar[str]
    input_symbol: ClassVar[str]
    #: the arm adds G(θ) of its nominal link masses to the joint torque (a robot whose torque
    #: interface compensates gravity itself, as the Franka Panda's does); see ActuatedArm
    gravity_compensation: bool = False

    u_max: torch.Tensor
    input_gain: torch.Tensor
    damping: torch.Tensor
    armature: torch.Tensor

    def __init__(self, u_max, input_gain, damping, armature):
        super().__init__()
        f64 = torch.float64
        for name, values in (("u_max", u_max), ("input_gain", input_gain), ("damping", damping),
                             ("armature", armature)):
            self.register_buffer(name, torch.as_tensor(values, dtype=f64).clone())

    @property
    def n_joints(self) -> int:
        return int(self.u_max.shape[0])

    @classmethod
    @abstractmethod
    def from_config(cls, description: SerialChainDescription, key: str = "robot.actuator",
                    **options: Any) -> Actuator:
        """Build from the robot config's actuator block; errors name ``key.<option>``."""

    def drive(self, u: torch.Tensor, motor_gain: torch.Tensor | None = None) -> torch.Tensor:
        """Joint torque from the input, k ⊙ g ⊙ u (B, n) N m, for u (B, n) in the input unit."""
        k = self.input_gain if motor_gain is None else self.input_gain * motor_gain
        return k * u

    def joint_torque(self, qd: torch.Tensor, u: torch.Tensor,
                     motor_gain: torch.Tensor | None = None) -> torch.Tensor:
        """Net actuator torque at the joints, k ⊙ g ⊙ u − b ⊙ θ̇ (B, n) N m."""
        return self.drive(u, motor_gain) - self.damping * qd

    def max_joint_torque(self) -> torch.Tensor:
        """|k| u_max (n,) N m: the largest torque at the joint, at zero speed (the stall torque of
        a DC motor, the effort bound of a torque source)."""
        return self.input_gain.abs() * self.u_max

    def rotor_energy(self, qd: torch.Tensor) -> torch.Tensor:
        """Kinetic energy of the reflected rotor inertia, ½ Σ J θ̇² (B,) J."""
        return 0.5 * (self.armature * qd**2).sum(-1)

    @abstractmethod
    def constants(self) -> dict[str, Any]:
        """The actuator's config values as plain floats/lists (for checkpoint signatures, logs)."""

