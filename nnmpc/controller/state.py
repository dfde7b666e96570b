"""What the controller remembers between samples (:class:`ControllerState`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["ControllerState"]


@dataclass
class ControllerState:
    """The controller's memory of B robots between samples (None: nothing yet). Everything else
    it uses is either the model's weights, the disturbance estimator's filter or the forecaster's
    fit (each holds its own), or recomputed at each sample.

    Attributes:
        k: samples stepped so far.
        theta_1, theta_2: θ(k−1), θ(k−2) (B, n) rad as used (a held robot's estimate);
            ok_1, ok_2: (B,) bool, the measurement was valid (measured, not rejected).
        u_1, u_2: u(k−1), u(k−2) (B, n) applied; u_ok_1, u_ok_2: (B,) bool, applied as
            commanded (finite, within ±u_max: the plant did not clip them).
        estimate: θ used by the NMPC at k−1 (B, n) rad (the measurement gate's reference).
        prediction: x̂(k) (B, n) rad, predicted at k−1 (what adaptation compares θ(k) with).
        plan: the last plan (B, N_C, n), the solver's warm start.
        rejections: (B,) long, measurements rejected by the gate in a row.
        adapt_skipped_total: adaptation rows skipped over the run; measurement_holds: samples
            × robots at which the model's estimate replaced the measurement.
        frozen: (B,) bool, robots whose adaptation a :class:`~nnmpc.controller.guard.StepGuard`
            froze: their updates are skipped (and counted, with the event "frozen by the guard")
            until the guard clears it; None: none.
    """

    k: int = 0
    theta_1: torch.Tensor | None = None
    theta_2: torch.Tensor | None = None
    ok_1: torch.Tensor | None = None
    ok_2: torch.Tensor | None = None
    u_1: torch.Tensor | None = None
    u_2: torch.Tensor | None = None
    u_ok_1: torch.Tensor | None = None
    u_ok_2: torch.Tensor | None = None
    estimate: torch.Tensor | None = None
    prediction: torch.Tensor | None = None
    plan: torch.Tensor | None = None
    rejections: torch.Tensor | None = None
    adapt_skipped_total: int = 0
    measurement_holds: int = 0
    frozen: torch.Tensor | None = None

    @property
    def has_transition(self) -> bool:
        """θ(k−1), θ(k−2) and u(k−1) are known: a transition can be learned from."""
        return self.theta_1 is not None and self.theta_2 is not None and self.u_1 is not None

    def remember_measurement(self, theta: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Shift θ(k) (B, n) and its validity (B,) into the history; returns θ(k−1) for the NMPC
        (θ(k) itself at the first sample)."""
        self.theta_2, self.ok_2 = self.theta_1, self.ok_1
        self.theta_1, self.ok_1 = theta, valid
        theta_prev = self.estimate if self.estimate is not None else theta
        self.estimate = theta
        return theta_prev

    def remember_input(self, u: torch.Tensor, u_max: torch.Tensor) -> None:
        """Shift u(k) (B, n) into the history, with whether it is applied as commanded."""
        self.u_2, self.u_1 = self.u_1, u
        self.u_ok_2 = self.u_ok_1
        self.u_ok_1 = torch.isfinite(u).all(-1) & (u.abs() <= u_max.to(u)).all(-1)
