"""Plant integrators: the same RK4 under zero-order hold on two rigid-body engines.

- :class:`~nnmpc.robot.backends.torch_backend.TorchBackend`: the batched, differentiable torch
  dynamics (:meth:`ActuatedArm.joint_acceleration`); best for large batches and the only one
  for float32 or a GPU.
- :class:`~nnmpc.robot.backends.pinocchio_backend.PinocchioBackend`: pinocchio's articulated-
  body algorithm on a model built from the same description, float64, one instance at a time;
  best for a few instances (the simulated robot of a closed loop).

Both take (B, n) tensors and return the state after ``substeps`` RK4 steps and the angles at
every RK4 node.

- :class:`~nnmpc.robot.backends.mujoco_backend.MujocoBackend` (``plant.backend=mujoco``, the
  ``mujoco`` extra): not RK4 but MuJoCo's own integrator, with contacts, joint limits and model
  mismatch, behind the same interface (its nodes are MuJoCo states at the RK4 node times).
"""

from __future__ import annotations

from typing import Protocol

import torch


class PlantBackend(Protocol):
    name: str

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, masses: torch.Tensor,
                gain: torch.Tensor, h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``substeps`` RK4 steps of length h (s) with the input u (B, n) held; returns q, q̇
        (B, n) after them and the angles at every node (B, substeps + 1, n)."""
        ...


def pinocchio_available() -> bool:
    """Whether the ``pin`` package (pinocchio) imports."""
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True
