"""The closed loop's Rerun recording as one observer of the loop (:mod:`nnmpc.sim.record`).

A single run records its one robot (:func:`~nnmpc.viz.scene.log_static_scene`,
:func:`~nnmpc.viz.scene.log_sample`); a campaign the first ``campaign.record`` robots side by side
and the aggregate series (:mod:`nnmpc.viz.campaign_recording`), and the events of the recorded
robots only (the recording's size must not grow with B). The runner attaches it; the loop knows
nothing of Rerun.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from nnmpc.sim.record import Observer, RunInfo, SampleRecord
from nnmpc.viz.campaign_recording import log_campaign_sample, log_campaign_scene
from nnmpc.viz.scene import log_sample, log_static_scene

__all__ = ["RecordingObserver"]


class RecordingObserver(Observer):
    """Record the run with the logger that ``open_logger()`` returns (a
    :class:`~nnmpc.viz.RerunLogger`, opened when the run starts; its scene is logged with the
    first sample). Its close failing is reported by the loop as ``recording_error``."""

    name = "recording"

    def __init__(self, open_logger: Callable[[], Any]):
        self.open_logger = open_logger
        self.logger: Any = None
        self.run: RunInfo | None = None
        self.layout: Any = None

    def on_start(self, run: RunInfo) -> None:
        self.run = run
        self.logger = self.open_logger()
        self.rows = set(range(min(run.campaign.record, run.world.batch_size))) if run.as_campaign else {0}

    def _log_scene(self, run: RunInfo) -> None:
        world, adaptation = run.world, run.controller.adaptation
        if run.as_campaign:
            self.layout = log_campaign_scene(self.logger, world.scenarios, world.robot, run.numbers,
                                             run.campaign.record, adaptation)
        else:
            self.layout = log_static_scene(self.logger, world.scenario, world.robot, adaptation)

    def on_sample(self, r: SampleRecord) -> None:
        run, logger = self.run, self.logger
        assert run is not None
        if self.layout is None:
            self._log_scene(run)
        world = run.world
        fe = r.object_forecast_error
        if run.as_campaign:
            log_campaign_sample(logger, self.layout, r.k, r.t, kinematics=world.kin, scenarios=world.scenarios,
                                theta=r.theta, theta_dot=r.theta_dot, ee=r.ee, desired=r.desired.numpy(),
                                tracking_error=r.tracking_error.numpy(), clearance=r.clearance.numpy(), step=r.step,
                                link_masses=r.link_masses, forecast_error=fe)
        else:
            log_sample(logger, self.layout, r.k, r.t, kinematics=world.kin, scenario=world.scenario,
                       theta=r.theta[0], theta_dot=r.theta_dot[0], ee=r.ee[0], desired=r.desired[0].numpy(),
                       tracking_error=float(r.tracking_error[0]), clearance=float(r.clearance[0]), step=r.step,
                       link_masses=r.link_masses[0], forecast_error=None if fe is None else fe[0])
            c = r.contacts
            if c is not None and hasattr(logger, "log_contacts"):
                logger.log_contacts(c["point"][0], float(c["force"][0]), bool(c["self"][0]))
        numbers = run.numbers
        for b, e in r.events:
            if b in self.rows:
                text = f"robot {numbers[b]}: {e}" if run.as_campaign else e
                logger.log_event(f"t={r.t:.1f}s: {text}")

    def flush(self) -> None:
        if self.logger is not None:
            self.logger.flush()

    def on_end(self, error: BaseException | None) -> None:
        if self.logger is None:
            return
        if error is not None:
            with contextlib.suppress(Exception):
                self.logger.log_event(f"run interrupted: {error!r}", level="ERROR")
        self.logger.close()
