"""A first-order joint model: the simplest :class:`JointPredictionModel` (test double, baseline).

Per joint i, the increment relaxes towards a u-proportional value, as a geared DC motor
without load does (docs/model.md#eq-12 with the rigid body ignored):

    Δθ̂_i(k+1) = a_i Δθ_i(k) + b_i V_i(k),     θ̂(k+1) = θ(k) + Δθ̂(k+1)

With a = exp(−T/τ_m) and b = (1 − a) ω_ss T / V_max it has the paper motors' time constant τ_m
and steady speed ω_ss at V_max (:meth:`FirstOrderJointModel.paper_motors`). It is linear in the
inputs and cheap, so the solver tests use it where the true dynamics (the oracle) are too slow.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from nnmpc.predictors.base import JointPredictionModel

__all__ = ["FirstOrderJointModel"]


class FirstOrderJointModel(JointPredictionModel):
    """Δθ̂(k+1) = a ⊙ Δθ(k) + b ⊙ u(k) per joint (B, n); a, b are (n,) buffers.

    Args:
        a: per-joint increment decay (dimensionless), 0 ≤ a < 1.
        b: per-joint gain in rad per input unit per sample.
        dtype: buffer dtype.
    """

    a: torch.Tensor
    b: torch.Tensor

    def __init__(self, a: Sequence[float], b: Sequence[float], dtype: torch.dtype = torch.float64):
        super().__init__()
        a_t = torch.as_tensor(a, dtype=dtype)
        b_t = torch.as_tensor(b, dtype=dtype)
        if a_t.shape != b_t.shape or a_t.dim() != 1:
            raise ValueError(
                f"a and b must be (n,) of equal length, got {a_t.shape} and {b_t.shape}"
            )
        self.register_buffer("a", a_t)
        self.register_buffer("b", b_t)

    @classmethod
    def paper_motors(
        cls,
        sample_time: float = 0.5,
        v_max: float = 24.0,
        steady_speed: Sequence[float] = (0.305, 0.305, 2.56, 2.56),
        time_constant: float = 3.3,
        dtype: torch.dtype = torch.float64,
    ):
        """The orders of magnitude of docs/model.md#orders-of-magnitude: ω_ss ≈ 0.305 rad/s (joints 1–2) and 2.56 rad/s
        (joints 3–4) at 24 V, time constant ≈ 3.3 s."""
        a = math.exp(-sample_time / time_constant)
        return cls(
            [a] * len(steady_speed),
            [(1 - a) * w * sample_time / v_max for w in steady_speed],
            dtype,
        )

    def step(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1) (B, n) rad from θ(k), θ(k−1) (B, n) rad and u(k) (B, n) (``u_prev``,
        u(k−1), is accepted and not used: the state is (θ, θ̇))."""
        return theta + self.a * (theta - theta_prev) + self.b * u

    def rollout(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        inputs: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1 … k+H) (B, H, n) rad for inputs (B, H, n) (differentiable;
        ``u_prev`` is accepted and not used)."""
        if inputs.dim() != 3:
            raise ValueError(f"inputs must be (B, H, n), got {tuple(inputs.shape)}")
        cur, prev = theta, theta_prev
        out = []
        bv = self.b * inputs
        for j in range(inputs.shape[1]):
            nxt = cur + self.a * (cur - prev) + bv[:, j]
            out.append(nxt)
            prev, cur = cur, nxt
        return torch.stack(out, 1)
