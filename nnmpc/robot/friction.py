"""Joint friction [8]: D(θ̇) = D_v θ̇ + D_d sgn(θ̇), the sign smoothed as tanh(θ̇ / s)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class JointFriction(nn.Module):
    """Viscous ``D_v`` (n,) N m s/rad and Coulomb ``D_d`` (n,) N m friction per joint; ``smoothing``
    s rad/s makes the Coulomb term integrable (docs/model.md#friction: 0.01)."""

    viscous: torch.Tensor
    coulomb: torch.Tensor

    def __init__(self, viscous: Sequence[float], coulomb: Sequence[float], smoothing: float = 0.01):
        super().__init__()
        self.register_buffer("viscous", torch.tensor(list(viscous), dtype=torch.float64))
        self.register_buffer("coulomb", torch.tensor(list(coulomb), dtype=torch.float64))
        self.smoothing = float(smoothing)

    def forward(self, qd: torch.Tensor, viscous_scale: torch.Tensor | None = None,
                coulomb: torch.Tensor | None = None) -> torch.Tensor:
        """D(θ̇) (B, n) N m for joint speeds (B, n) rad/s.

        A plant that differs from its description (:class:`~nnmpc.robot.plant.PlantMismatch`)
        passes ``viscous_scale`` (B, n), a factor on D_v, and ``coulomb`` (B, n) N m, its own D_d;
        None: the description's."""
        viscous = self.viscous if viscous_scale is None else self.viscous * viscous_scale
        d_d = self.coulomb if coulomb is None else coulomb
        return viscous * qd + d_d * torch.tanh(qd / self.smoothing)
