"""RK4 of the torch dynamics, all instances at once (optionally ``torch.compile``-d)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import torch

from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.backends import PlantParameters

COMPILE_CACHE = Path(__file__).resolve().parents[3] / ".torch_compile_cache"


def rk4_step(acceleration: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], q: torch.Tensor,
             qd: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """One classical RK4 step of length h (s) of q̈ = acceleration(q, q̇); returns (q, q̇) after it."""
    a1 = acceleration(q, qd)
    v2 = qd + 0.5 * h * a1
    a2 = acceleration(q + 0.5 * h * qd, v2)
    v3 = qd + 0.5 * h * a2
    a3 = acceleration(q + 0.5 * h * v2, v3)
    v4 = qd + h * a3
    a4 = acceleration(q + h * v3, v4)
    return (q + (h / 6.0) * (qd + 2.0 * v2 + 2.0 * v3 + v4),
            qd + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4))


class TorchBackend:
    """Batched RK4 of :meth:`ActuatedArm.joint_acceleration`.

    Args:
        robot: the arm (its dtype and device are the state's).
        compile: run each RK4 substep as one ``torch.compile``-d graph (fused C++ loops); the
            first step compiles (tens of seconds, cached in ``.torch_compile_cache`` inside the
            project unless TORCHINDUCTOR_CACHE_DIR is set).
    """

    name = "torch"

    def __init__(self, robot: ActuatedArm, compile: bool = False):
        self.robot = robot
        self.compiled = bool(compile)
        self._substep = self._rk4_substep
        if self.compiled:
            os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(COMPILE_CACHE))
            self._substep = torch.compile(self._rk4_substep, dynamic=False, fullgraph=True)

    def _rk4_substep(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, masses: torch.Tensor,
                     gain: torch.Tensor, h: float, overrides: dict[str, torch.Tensor]
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        return rk4_step(lambda q_, qd_: self.robot.joint_acceleration(q_, qd_, u, masses, gain, **overrides),
                        q, qd, h)

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, params: PlantParameters,
                h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        nodes = [q]
        overrides = params.dynamics_overrides()
        for _ in range(substeps):
            q, qd = self._substep(q, qd, u, params.masses, params.gain, h, overrides)
            if params.stops is not None:
                q, qd = params.stops.apply(q, qd)
            nodes.append(q)
        return q, qd, torch.stack(nodes, 1)
