"""The control task: what the NMPC problem of each sample asks for (docs/model.md#nmpc, #scenarios).

A :class:`ControlTask` turns the controller's state at sample k (θ(k), θ(k−1), u(k−1)) and the
object forecasts into the :class:`~nnmpc.mpc.rollout.MPCProblem` of B robots: the desired EE
points over the horizon (a known reference path, or the forecast of a moving target), the forecast
spheres and the static boxes. It holds the task's geometry, never the plant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from nnmpc.mpc.rollout import MPCProblem, Obstacles

__all__ = ["ControlTask"]

#: m: where an object that has not been seen yet (or is not measured) is assumed to be
FAR_AWAY = 1.0e3


@dataclass
class ControlTask:
    """The task of B robots.

    Attributes:
        sample_time: T, s.
        reference: times (H,) s → desired EE points (H, 3) or (B, H, 3) m, or None when the
            reference is the forecast of object ``target_index`` (a moving target).
        target_index: which forecast object is the target, or None.
        box_centers: static boxes (1 or B, K, 3) m, or None.
        box_half_extents: (K, 3) or (B, K, 3) m, or None.
        sphere_radii: radii of the forecast objects that are obstacles (all but the target),
            (S,) or (B, S) m, or None.
    """

    sample_time: float
    reference: Callable[[np.ndarray], np.ndarray] | None = None
    target_index: int | None = None
    box_centers: torch.Tensor | None = None
    box_half_extents: torch.Tensor | None = None
    sphere_radii: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.reference is None and self.target_index is None:
            raise ValueError("control task: needs a reference path or a target to forecast")

    def desired_and_spheres(self, t: float, horizon: int, batch: int, forecast: torch.Tensor | None,
                            dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Desired points (B, N_P, 3) and forecast sphere centres (B, N_P, S, 3) or None, from
        the object forecast (B, N_P, n_obj, 3) (NaN where unknown: placed far away)."""
        if forecast is not None:
            forecast = torch.nan_to_num(forecast.to(dtype), nan=FAR_AWAY)
        if self.target_index is not None:
            if forecast is None:
                raise ValueError("control task: a moving target needs object measurements")
            i = self.target_index
            desired = forecast[:, :, i]
            spheres: torch.Tensor | None = torch.cat([forecast[:, :, :i], forecast[:, :, i + 1:]], 2)
        else:
            assert self.reference is not None
            times = t + self.sample_time * np.arange(1, horizon + 1)
            desired = torch.as_tensor(self.reference(times), dtype=dtype)
            desired = desired.expand(batch, -1, -1) if desired.dim() == 2 else desired
            spheres = forecast
        if spheres is not None and spheres.shape[2] == 0:
            spheres = None
        return desired, spheres

    def problem(self, theta: torch.Tensor, theta_prev: torch.Tensor, u_prev: torch.Tensor | None,
                desired: torch.Tensor, spheres: torch.Tensor | None, output_offset: torch.Tensor | None = None,
                input_offset: torch.Tensor | None = None) -> MPCProblem:
        """The MPC problem of B robots at this sample, with the disturbance estimate's offsets
        d(k) (B, n) (output offset in target units, input offset in input units; None: none)
        that every one-step prediction of its rollout carries (docs/model.md#disturbance)."""
        dtype = theta.dtype

        def cast(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x.to(dtype)

        obstacles = Obstacles(spheres, cast(self.sphere_radii) if spheres is not None else None,
                              cast(self.box_centers), cast(self.box_half_extents))
        return MPCProblem(theta, theta_prev, desired, obstacles, u_prev, cast(output_offset), cast(input_offset))
