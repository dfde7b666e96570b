"""Interfaces shared by the prediction models the NMPC rolls out.

Any joint-space prediction model the controller uses (the learned joint MLPs of SPEC §5, the
oracle that steps a copy of the true plant, a test double) implements
:class:`JointPredictionModel`. Shapes are batch-first: B independent robots, n joints,
H prediction steps.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class JointPredictionModel(Protocol):
    """One-step joint-angle predictor, x̂(k+1) = f(θ(k), Δθ(k), V(k)) (paper eqs. [13]–[15]).

    ``step(theta, theta_prev, voltage)``: θ(k) (B, n) rad, θ(k−1) (B, n) rad, V(k) (B, n) volt →
    θ̂(k+1) (B, n) rad.

    ``rollout(theta, theta_prev, voltages)``: feeds predictions back for H = voltages.shape[1]
    steps; voltages (B, H, n) volt → predicted angles θ̂(k+1..k+H) (B, H, n) rad. It must be
    differentiable in ``voltages`` (the shooting solver backpropagates through it).
    """

    def step(self, theta: torch.Tensor, theta_prev: torch.Tensor, voltage: torch.Tensor) -> torch.Tensor: ...

    def rollout(self, theta: torch.Tensor, theta_prev: torch.Tensor, voltages: torch.Tensor) -> torch.Tensor: ...
