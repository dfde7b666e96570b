"""What the controller receives and returns at each sample."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from nnmpc.mpc.objective import SolveResult

__all__ = ["ControlStep", "Measurement"]


@dataclass
class Measurement:
    """What the sensors report at sample k.

    t: time, s. theta: joint angles (B, n) rad (a row with NaN: not measured this sample).
    objects: positions of the forecast objects (B, n_obj, 3) m (NaN rows: not measured), or None.
    """

    t: float
    theta: torch.Tensor
    objects: torch.Tensor | None = None


@dataclass
class ControlStep:
    """The controller's output and diagnostics for one sample (batch rows = robots).

    u: the input to apply (B, n). held: (B,) the measurement was missing or rejected and the
    model's estimate was used. ete: (B,) EᵀE = Σ e² of the identification error (NaN before the
    first prediction or for a held robot). adapt_skipped: (B,) joint rows whose adaptation
    update was skipped. a_posteriori_error, error_bound: |ε| and λ|e| (B, n) of Theorem 1 when
    the adaptation reports them, else None. output_offset, input_offset: the disturbance
    offsets d(k) (B, n) the NMPC problem and the prediction carried, or None.
    """

    u: torch.Tensor
    solve: SolveResult
    desired: torch.Tensor
    object_forecast: torch.Tensor | None
    theta_estimate: torch.Tensor
    held: torch.Tensor
    prediction_next: torch.Tensor
    ete: torch.Tensor
    adapt_skipped: torch.Tensor
    a_posteriori_error: torch.Tensor | None = None
    error_bound: torch.Tensor | None = None
    adapt_time: float = 0.0
    forecast_time: float = 0.0
    events: list[tuple[int, str]] = field(default_factory=list)
    output_offset: torch.Tensor | None = None
    input_offset: torch.Tensor | None = None

    @property
    def v_star(self) -> torch.Tensor:
        """V*(k) of [18]/[26] per robot (B,): the optimal cost plus F = EᵀE."""
        return self.solve.cost + torch.nan_to_num(self.ete, nan=0.0)
