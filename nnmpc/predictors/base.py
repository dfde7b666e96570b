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
    """One-step joint-angle predictor, x̂(k+1) = f(θ(k), Δθ(k), V(k)[, V(k−1)]) (paper eqs.
    [13]–[15]).

    ``step(theta, theta_prev, voltage, voltage_prev=None)``: θ(k) (B, n) rad, θ(k−1) (B, n) rad,
    V(k) (B, n) volt, optionally V(k−1) (B, n) volt → θ̂(k+1) (B, n) rad.

    ``rollout(theta, theta_prev, voltages, voltage_prev=None)``: feeds predictions back for
    H = voltages.shape[1] steps; voltages V(k…k+H−1) (B, H, n) volt → predicted angles
    θ̂(k+1..k+H) (B, H, n) rad; step j > 0 takes voltages[:, j−1] as its previous voltage and
    step 0 takes ``voltage_prev``. It must be differentiable in ``voltages`` (the shooting solver
    backpropagates through it).

    ``voltage_prev`` is the voltage applied over the previous sample, V(k−1). Models that do not
    use it accept and ignore it; models that need it (:attr:`uses_voltage_prev` true, e.g. a
    :class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor` with
    ``inputs="paper+prev_voltage"``) raise ``ValueError`` when it is missing. Callers should
    always pass it when they have it; ``getattr(model, "uses_voltage_prev", False)`` says whether
    a model depends on it.

    Optional capability (offset-free MPC, ``controller.disturbance``): a model with
    ``supports_output_offset = True`` holds ``output_offset`` (B, n) in its output's units and
    ``input_offset`` (B, n) volt as state (None: none), which ``step`` and ``rollout`` apply (the
    NMPC's rollout passes no offset itself), and has ``input_offset_for`` and ``target_of``
    (:class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor`). The controller ignores the option,
    with a warning, for models without it (the oracle).
    """

    def step(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        voltage: torch.Tensor,
        voltage_prev: torch.Tensor | None = None,
    ) -> torch.Tensor: ...

    def rollout(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        voltages: torch.Tensor,
        voltage_prev: torch.Tensor | None = None,
    ) -> torch.Tensor: ...
