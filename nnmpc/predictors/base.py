"""The contract of the joint prediction models the NMPC rolls out.

Any joint-space prediction model the controller uses (the learned joint MLPs of docs/model.md#joint-predictors, the
oracle that steps a copy of the true plant, a test double) subclasses
:class:`JointPredictionModel`. Shapes are batch-first: B independent robots, n joints, H
prediction steps; u is the actuator input (V for DC motors, N m for torque-driven arms).

Optional abilities are declared, not probed:

- :attr:`JointPredictionModel.uses_previous_input`: the model needs u(k−1) (``u_prev``);
- :meth:`JointPredictionModel.adaptable_parameters`: the parameters online adaptation updates
  (none: the model is not adapted), with :meth:`JointPredictionModel.one_step_loss`;
- :class:`OffsetModel`: the model's predictions take a disturbance offset (offset-free MPC, see
  :mod:`nnmpc.estimation.disturbance`), passed per call (:func:`offset_kwargs`).

Batches: a model with per-instance parameters (B robots, each adapted on its own) reads a batch
of r·B rows problem-major (rows b·r … b·r + r − 1 use instance b), as multi-start solvers repeat
them; a single-instance model broadcasts over any batch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import nn

__all__ = ["InputResponse", "JointPredictionModel", "OffsetModel", "offset_kwargs"]


def offset_kwargs(output_offset: torch.Tensor | None, input_offset: torch.Tensor | None) -> dict[str, torch.Tensor]:
    """The keyword arguments that pass disturbance offsets (B, n) to an :class:`OffsetModel`'s
    ``step``, ``rollout`` and ``rollout_jet`` (``offset=``, ``input_offset=``); none for an offset
    that is None, so that any model takes the call when there is no offset."""
    out = {}
    if output_offset is not None:
        out["offset"] = output_offset
    if input_offset is not None:
        out["input_offset"] = input_offset
    return out


class JointPredictionModel(nn.Module, ABC):
    """One-step joint-angle predictor x̂(k+1) = f(θ(k), Δθ(k), u(k)[, u(k−1)]) (paper eqs.
    [13]–[15]), fed back over a horizon."""

    @property
    def uses_previous_input(self) -> bool:
        """Whether :meth:`step` and :meth:`rollout` need ``u_prev`` = u(k−1) (then they raise
        ``ValueError`` without it)."""
        return False

    @abstractmethod
    def step(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
             u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """θ̂(k+1) (B, n) rad from θ(k), θ(k−1) (B, n) rad, u(k) (B, n) and u(k−1) (B, n)."""

    @abstractmethod
    def rollout(self, theta: torch.Tensor, theta_prev: torch.Tensor, inputs: torch.Tensor,
                u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """θ̂(k+1 … k+H) (B, H, n) rad, feeding predictions back, for inputs u(k … k+H−1)
        (B, H, n); step j > 0 takes inputs[:, j−1] as its previous input and step 0 ``u_prev``.
        Differentiable in ``inputs`` (the shooting solvers backpropagate through it)."""

    def adaptable_parameters(self) -> list[nn.Parameter]:
        """The parameters online adaptation updates (default: none)."""
        return []

    def one_step_loss(self, theta_next: torch.Tensor, theta: torch.Tensor, theta_prev: torch.Tensor,
                      u: torch.Tensor, u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """½ Σ Γ² of the one-step prediction of θ(k+1) = ``theta_next`` (scalar), the loss online
        adaptation differentiates; needed when :meth:`adaptable_parameters` is not empty."""
        raise NotImplementedError(f"{type(self).__name__} is not adaptable")


@dataclass
class InputResponse:
    """A model's raw one-step output x̂(v) (B, n) in target units under an input offset v (B, n),
    and its derivative ∂x̂/∂v: (B, n), the diagonal, when joint i's output depends on v_i only,
    else the Jacobian (B, n, n) [b, i, j] = ∂x̂_i/∂v_j, which ``may_be_singular`` (an input that no
    output sees) or not."""

    value: torch.Tensor
    jacobian: torch.Tensor
    may_be_singular: bool = False


class OffsetModel(JointPredictionModel):
    """A model that carries a disturbance offset over the horizon (offset-free MPC).

    Its ``step``, ``rollout`` (and ``rollout_jet``) take ``input_offset=`` (B, n) in input units,
    added to u(k) and u(k−1) of every one-step prediction, and ``offset=`` (B, n) in target units,
    added to every one-step output; None: none. The NMPC problem carries the disturbance
    estimate's offsets (:class:`~nnmpc.mpc.rollout.MPCProblem`), the model holds none."""

    @abstractmethod
    def output(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
               u_prev: torch.Tensor | None = None) -> torch.Tensor:
        """The raw one-step output (B, n) in target units, without any offset."""

    @abstractmethod
    def target_of(self, theta_next: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """The output's target (B, n) for a measured transition θ(k) → θ(k+1)."""

    #: Newton steps the input-offset estimate takes with this model
    #: (:func:`nnmpc.estimation.input_offset.solve_input_offset`)
    newton_iterations: int = 4

    @abstractmethod
    def input_response(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
                       u_prev: torch.Tensor | None, v: torch.Tensor) -> InputResponse:
        """The raw one-step output (B, n) with the input offset v (B, n) added to u(k) and u(k−1),
        and its derivative in v (for the input-disturbance estimate,
        :mod:`nnmpc.estimation.input_offset`). No gradient flows."""
