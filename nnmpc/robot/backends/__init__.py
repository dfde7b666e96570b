"""Plant integrators: the same RK4 under zero-order hold on two rigid-body engines.

- :class:`~nnmpc.robot.backends.torch_backend.TorchBackend`: the batched, differentiable torch
  dynamics (:meth:`ActuatedArm.joint_acceleration`); best for large batches and the only one
  for float32 or a GPU.
- :class:`~nnmpc.robot.backends.pinocchio_backend.PinocchioBackend`: pinocchio's articulated-
  body algorithm on a model built from the same description, float64, one instance at a time;
  best for a few instances (the simulated robot of a closed loop).

Both take (B, n) tensors and the plant's true parameters (:class:`PlantParameters`) and return
the state after ``substeps`` RK4 steps and the angles at every RK4 node. Where the plant has
joint stops (:class:`JointStops`), both apply them after every RK4 step, the same way.

- :class:`~nnmpc.robot.backends.mujoco_backend.MujocoBackend` (``plant.backend=mujoco``, the
  ``mujoco`` extra): not RK4 but MuJoCo's own integrator, with contacts, MuJoCo joint limits
  (instead of the stops) and the same true parameters, behind the same interface (its nodes are
  MuJoCo states at the RK4 node times).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

__all__ = ["JointStops", "PlantBackend", "PlantParameters", "pinocchio_available"]


@dataclass(frozen=True)
class JointStops:
    """Hard, inelastic joint stops: after every RK4 step an angle beyond ``lower`` or ``upper``
    (n,) rad is put back on it, and its velocity into the stop is zeroed (a velocity pointing back
    inside is kept). ±inf where a joint has no stop (continuous joints)."""

    lower: torch.Tensor
    upper: torch.Tensor

    def apply(self, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(q, q̇) (B, n) after the stops."""
        over, under = q > self.upper, q < self.lower
        q = torch.where(over, self.upper, torch.where(under, self.lower, q))
        into = (over & (qd > 0)) | (under & (qd < 0))
        return q, torch.where(into, torch.zeros_like(qd), qd)


@dataclass
class PlantParameters:
    """The true parameters of B plant instances, as the backends integrate them.

    masses: link masses (B, n) kg. gain: actuator gain factors (B, n). viscous_scale: factor on
    the viscous friction D_v (B, n). coulomb: Coulomb friction D_d (B, n) N m. armature_scale:
    factor on the reflected rotor inertia (B, n). payload: point mass at the end effector (B,) kg.
    stops: the joint stops, or None. The four mismatch fields are None where every instance is
    as described (the dynamics then compute exactly what they did without them).
    """

    masses: torch.Tensor
    gain: torch.Tensor
    viscous_scale: torch.Tensor | None = None
    coulomb: torch.Tensor | None = None
    armature_scale: torch.Tensor | None = None
    payload: torch.Tensor | None = None
    stops: JointStops | None = None

    def dynamics_overrides(self) -> dict[str, torch.Tensor]:
        """The keyword arguments of :meth:`~nnmpc.robot.arm.ActuatedArm.joint_acceleration` that
        are not as described."""
        fields = {"viscous_scale": self.viscous_scale, "coulomb": self.coulomb,
                  "armature_scale": self.armature_scale, "payload": self.payload}
        return {k: v for k, v in fields.items() if v is not None}


class PlantBackend(Protocol):
    name: str

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, params: PlantParameters,
                h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``substeps`` RK4 steps of length h (s) with the input u (B, n) held, each followed by
        the joint stops of ``params``; returns q, q̇ (B, n) after them and the angles at every
        node (B, substeps + 1, n)."""
        ...


def pinocchio_available() -> bool:
    """Whether the ``pin`` package (pinocchio) imports."""
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True
