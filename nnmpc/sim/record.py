"""What the closed loop tells its observers: the run before sample 0, one record per sample, the end.

The loop (:func:`nnmpc.sim.closed_loop.run_closed_loop`) only simulates: per sample it builds one
:class:`SampleRecord` (the plant's true state, the input applied, the controller's plan and
predictions, the true errors, the events) and hands it to every :class:`Observer` in order. What
becomes of the records is the observers' job: the time series (:class:`~nnmpc.sim.observers.
HistoryObserver`), the metrics and their files (:class:`~nnmpc.sim.observers.MetricsObserver`), the
progress bar, the snapshots, and the Rerun recording (:class:`nnmpc.viz.observer.RecordingObserver`,
attached by the runner: the simulation layer does not depend on the viewer).

Every run is a batch of B robots, a single run a campaign of one; :attr:`RunInfo.as_campaign` only
says how the observers lay their outputs out (per-robot results and a robot axis, or the single
run's flat ones), never what the loop does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from nnmpc.controller import ControlStep

if TYPE_CHECKING:  # the loop's pieces, for the annotations only
    from nnmpc.controller import NeuroPredictiveController
    from nnmpc.sim.campaign import Campaign, Draw
    from nnmpc.sim.world import World

__all__ = ["Observer", "RunInfo", "SampleRecord"]

#: the loop's time accounts (s): the controller's solve, adaptation and forecast, the plant's
#: integration, the true metrics (monitor) and the observers (log)
TIMING_KEYS = ("solve", "plant", "adapt", "forecast", "log", "monitor")


@dataclass
class RunInfo:
    """The run the observers watch, given before sample 0.

    Attributes:
        world: the B robots' plants and scenarios (:class:`~nnmpc.sim.world.World`).
        controller: the controller of the B robots.
        draws: each robot's draw (its campaign number ``draw.robot`` and drawn values).
        campaign: the campaign's settings (``record``: robots shown in the recording).
        as_campaign: lay the outputs out per robot (a campaign config, or B > 1).
        n_samples: samples planned. sample_time: T, s. run_dir: where the results go.
        settings: the run's settings as ``metrics.json`` reports them.
        actuator_warnings: what the actuator check said of the robots' masses.
        timing: the loop's time accounts (:data:`TIMING_KEYS`), s, summed over the samples so far.
        wall0: ``time.perf_counter()`` at the start.
    """

    world: World
    controller: NeuroPredictiveController
    draws: list[Draw]
    campaign: Campaign
    as_campaign: bool
    n_samples: int
    sample_time: float
    run_dir: Path
    settings: dict[str, Any]
    actuator_warnings: list[str]
    timing: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TIMING_KEYS, 0.0))
    wall0: float = 0.0

    @property
    def numbers(self) -> list[int]:
        """Each batch row's robot number in the campaign."""
        return [d.robot for d in self.draws]


@dataclass
class SampleRecord:
    """Sample k of B robots (batch rows), as the world saw it.

    Attributes:
        k: the sample index. t: its time, s.
        theta, theta_dot: the plants' true state at t (B, n) rad, rad/s.
        u: the input applied over [t, t + T) (B, n).
        ee: the true end-effector position at t (B, 3) m. desired: the reference at t (B, 3) m.
        tracking_error: D_P = |ee − desired| (B,) m.
        clearance: the true clearance at t (B,) m; clearance_period: its minimum over the
            period's RK4 nodes (B,) m (docs/model.md#metrics).
        link_masses: the plants' link masses (B, n) kg. link_distances: each link's true
            distance to each obstacle at t (B, C, M) m.
        contacts: the period's contacts when the plant simulates them (MuJoCo): ``obstacle``,
            ``self`` (B,) bool, ``force`` (B,) N, ``point`` (B, 3) m; else None.
        object_forecast_error: the largest error of each object's forecast over the horizon
            (B, n_obj) m, or None without forecast objects.
        horizon_error: |θ(k) − θ̂(k)| of the N_P-step prediction (B, n) rad (NaN too early).
        theta_next: the plants' true state at t + T (B, n) rad.
        step: the controller's output and diagnostics (plan, predictions, EᵀE, ...).
        events: (row, text) of what happened at this sample (scheduled events, the controller's).
    """

    k: int
    t: float
    theta: torch.Tensor
    theta_dot: torch.Tensor
    u: torch.Tensor
    ee: torch.Tensor
    desired: torch.Tensor
    tracking_error: torch.Tensor
    clearance: torch.Tensor
    clearance_period: torch.Tensor
    link_masses: torch.Tensor
    link_distances: np.ndarray
    contacts: dict[str, np.ndarray] | None
    object_forecast_error: np.ndarray | None
    horizon_error: np.ndarray
    theta_next: torch.Tensor
    step: ControlStep
    events: list[tuple[int, str]]


class Observer:
    """Something that watches a closed loop; every method is optional (the defaults do nothing).

    ``on_start(run)`` before sample 0 (an error there stops the run before anything is written,
    and no observer is ended: open resources here, log to them from the first sample);
    ``on_sample(record)`` after each completed sample, in the order the observers were given;
    ``flush()`` when a snapshot makes what was observed durable; ``on_end(error)`` once at the end
    (``error``: what stopped the run early, or None), after the results are written. An observer
    whose ``on_end`` raises is reported in the metrics as ``<name>_error`` (the run's results are
    kept)."""

    #: the name in ``<name>_error`` of the metrics
    name = "observer"

    def on_start(self, run: RunInfo) -> None:
        """The run is about to start."""

    def on_sample(self, record: SampleRecord) -> None:
        """Sample ``record.k`` is complete."""

    def flush(self) -> None:
        """Make what was observed so far durable (a snapshot)."""

    def on_end(self, error: BaseException | None) -> None:
        """The run is over (``error``: why it stopped early, or None)."""
