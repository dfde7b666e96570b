"""The closed loop's own observers: the time series, the metrics and their files, the progress bar,
the snapshots, and a per-sample callback (:mod:`nnmpc.sim.record` for the protocol).

Files (docs/model.md#metrics): a single run's ``timeseries.npz`` holds (N, ...) series and its
``metrics.json`` one robot's metrics; a campaign's (``as_campaign``) holds ``t`` (N,) and every
other series (B, N, ...), and ``robots``, ``aggregate``, ``counts`` and ``campaign``. Nothing is
lost: :class:`SnapshotObserver` refreshes both files atomically every ``every`` samples or
``seconds`` of wall time (and flushes the recording as often), and :class:`MetricsObserver` writes
them at the end before any other observer ends.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from nnmpc.io import write_json_atomic
from nnmpc.sim.history import History
from nnmpc.sim.metrics import aggregate, campaign_counts, robot_metrics
from nnmpc.sim.progress import Progress
from nnmpc.sim.record import Observer, RunInfo, SampleRecord

__all__ = ["CallbackObserver", "HistoryObserver", "MetricsObserver", "ProgressObserver", "SnapshotObserver",
           "saved_arrays"]

log = logging.getLogger(__name__)

#: time-series keys shared by all robots (one value per sample); the others have a robot axis
SHARED_KEYS = ("t", "solve_time", "forecast_time")


def _robot_arrays(a: dict[str, np.ndarray], b: int) -> dict[str, np.ndarray]:
    return {k: v if k in SHARED_KEYS else v[:, b] for k, v in a.items()}


def saved_arrays(a: dict[str, np.ndarray], batch: int, campaign: bool) -> dict[str, np.ndarray]:
    """What ``timeseries.npz`` holds: (T, ...) series for a single run; for a campaign ``t`` (T,)
    and every other series (B, T, ...) (a series shared by the batch, such as the solve time, is
    repeated for each robot, so that shards concatenate along the robot axis)."""
    if not campaign:
        return {k: v if k in SHARED_KEYS else v[:, 0] for k, v in a.items()}
    out = {}
    for k, v in a.items():
        if k == "t":
            out[k] = v
        elif k in SHARED_KEYS:
            out[k] = np.broadcast_to(v, (batch, *v.shape)).copy()
        else:
            out[k] = np.moveaxis(v, 1, 0)
    return out


class HistoryObserver(Observer):
    """The per-sample time series (:class:`~nnmpc.sim.history.History`, batch axis second)."""

    name = "history"

    def __init__(self) -> None:
        self.hist = History()

    def on_sample(self, r: SampleRecord) -> None:
        s = r.step
        nan = torch.full_like(r.theta, float("nan"))
        batch = r.theta.shape[0]
        self.hist.add(t=r.t, theta=r.theta, theta_dot=r.theta_dot, u=s.u, ee=r.ee, desired=r.desired,
                      tracking_error=r.tracking_error, clearance=r.clearance, clearance_period=r.clearance_period,
                      solve_time=s.solve.solve_time, iterations=s.solve.iterations.view(batch, -1).float().mean(-1),
                      cost=s.solve.cost, ete=s.ete, v_star=s.v_star, theta_pred_next=s.prediction_next,
                      predicted_theta=s.solve.prediction.theta, fallback=s.solve.fallback.float(),
                      held=s.held.float(), adapt_skipped=s.adapt_skipped.float(), forecast_time=s.forecast_time,
                      link_mass=r.link_masses,
                      a_posteriori_error=nan if s.a_posteriori_error is None else s.a_posteriori_error,
                      error_bound=nan if s.error_bound is None else s.error_bound, link_distances=r.link_distances)
        c = r.contacts
        if c is not None:  # the plant simulates contacts (MuJoCo): the period's, per robot
            self.hist.add(contact=c["obstacle"], contact_force=c["force"], self_contact=c["self"],
                          contact_point=c["point"])
        if r.object_forecast_error is not None:
            self.hist.add(object_forecast_error=r.object_forecast_error)
        self.hist.add(horizon_error=r.horizon_error)


class MetricsObserver(Observer):
    """The run's events and final state, and how they and the history become ``metrics.json`` and
    ``timeseries.npz`` (:meth:`write`; at the end :meth:`on_end`, first of all observers)."""

    name = "metrics"

    def __init__(self, history: HistoryObserver):
        self.history = history
        self.events: list[tuple[float, int, str]] = []
        self.run: RunInfo | None = None
        self.theta_next: torch.Tensor | None = None  # θ after the last completed sample
        self.metrics: dict[str, Any] = {}

    def on_start(self, run: RunInfo) -> None:
        self.run = run
        self.theta_next = run.world.plant.theta.clone()
        numbers = run.numbers
        self._event_text: Callable[[int, str], str] = (
            (lambda b, e: f"robot {numbers[b]}: {e}") if run.as_campaign else (lambda b, e: e))

    def on_sample(self, r: SampleRecord) -> None:
        for b, e in r.events:
            self.events.append((r.t, b, e))
            log.info("t=%.1f s: %s", r.t, self._event_text(b, e))
        self.theta_next = r.theta_next

    def _robots(self, a: dict[str, np.ndarray]) -> list[dict[str, Any]]:
        """Each robot's metrics from the series ``a`` (T, B, ...)."""
        run = self.run
        assert run is not None and self.theta_next is not None
        world, desc = run.world, run.world.robot.description
        final = self.theta_next.numpy()  # what the last sample's one-step prediction is compared with
        out = []
        for b, (sc, draw) in enumerate(zip(world.scenarios, run.draws, strict=True)):
            rm = robot_metrics(
                _robot_arrays(a, b), sc, final[b], world.robot.u_max.numpy(), desc.lower.numpy(), desc.upper.numpy(),
                desc.velocity_limits.numpy(), int(world.plant.clip_count[b].sum()), run.sample_time,
                joint_limit_hits=int(world.plant.stop_count[b].sum()))
            if run.as_campaign:
                rm = {"robot": draw.robot, **rm, "draw": draw.values}
            elif draw.values:
                rm["draw"] = draw.values
            out.append(rm)
        return out

    def compute(self, complete: bool) -> dict[str, Any]:
        """The metrics so far (``complete``: every planned sample ran)."""
        run = self.run
        assert run is not None
        wall = time.perf_counter() - run.wall0
        hist = self.history.hist
        m: dict[str, Any] = {"job": "campaign" if run.as_campaign else "closed_loop", "complete": complete,
                             "samples_planned": run.n_samples}
        n = len(hist)
        per_robot = self._robots(hist.arrays(n)) if n else []
        if not run.as_campaign:
            if per_robot:
                m.update(per_robot[0])
        else:
            m["campaign"] = run.campaign.describe()
            m["robots"] = per_robot
            m["aggregate"] = aggregate(per_robot)
            m["counts"] = campaign_counts(per_robot)
        m["samples"] = n
        m["wall_time_s"] = wall
        m["time_share"] = {k: v / wall for k, v in run.timing.items()}
        m["settings"] = run.settings
        numbers = run.numbers
        m["events"] = [{"t": t, "robot": numbers[b], "event": e} if run.as_campaign else {"t": t, "event": e}
                       for t, b, e in self.events]
        m["actuator_warnings"] = run.actuator_warnings
        return m

    def write(self, complete: bool) -> dict[str, Any]:
        """metrics.json and timeseries.npz, atomically (timeseries only when there are samples)."""
        run = self.run
        assert run is not None
        self.metrics = self.compute(complete)
        hist = self.history.hist
        if len(hist):
            hist.save(run.run_dir / "timeseries.npz", saved_arrays(hist.arrays(), run.world.batch_size,
                                                                    run.as_campaign))
        write_json_atomic(run.run_dir / "metrics.json", self.metrics)
        return self.metrics

    def rewrite(self) -> None:
        """metrics.json again, as :attr:`metrics` holds it now (an error added)."""
        assert self.run is not None
        write_json_atomic(self.run.run_dir / "metrics.json", self.metrics)

    def flush(self) -> None:
        self.write(complete=False)

    def on_end(self, error: BaseException | None) -> None:
        self.write(complete=error is None)
        if error is not None:
            assert self.run is not None
            self.metrics["error"] = repr(error)
            self.rewrite()
            log.error("run interrupted after %d of %d samples; partial results in %s", len(self.history.hist),
                      self.run.n_samples, self.run.run_dir)


class ProgressObserver(Observer):
    """A one-line progress bar on stderr with the tracking error and the clearance (a campaign's
    median and worst)."""

    name = "progress"

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.bar: Progress | None = None

    def on_start(self, run: RunInfo) -> None:
        self.bar = Progress(run.n_samples, enabled=self.enabled)
        self._note = self._campaign_note if run.as_campaign else self._single_note

    @staticmethod
    def _campaign_note(r: SampleRecord) -> str:
        dp, clearance = r.tracking_error, r.clearance_period
        return (f"D_P median {100 * float(dp.median()):6.2f} cm  max {100 * float(dp.max()):6.2f} cm"
                f"  clearance min {100 * float(clearance.min()):6.2f} cm")

    @staticmethod
    def _single_note(r: SampleRecord) -> str:
        return f"D_P {100 * float(r.tracking_error[0]):6.2f} cm  clearance {100 * float(r.clearance_period[0]):6.2f} cm"

    def on_sample(self, r: SampleRecord) -> None:
        assert self.bar is not None
        self.bar.update(r.k + 1, self._note(r))

    def on_end(self, error: BaseException | None) -> None:
        if self.bar is not None:
            self.bar.close()


class SnapshotObserver(Observer):
    """Every ``every`` samples or ``seconds`` of wall time, ``flush()`` the ``targets`` (the
    results files, the recording), but spending at most ~10 % of the run on it (a snapshot waits
    ten times the last one's cost)."""

    name = "snapshots"

    def __init__(self, targets: Sequence[Observer], every: int = 50, seconds: float = 10.0):
        self.targets = list(targets)
        self.every, self.seconds = int(every), float(seconds)
        self.last = time.perf_counter()
        self.cost = 0.0

    def on_start(self, run: RunInfo) -> None:
        self.last = time.perf_counter()

    def on_sample(self, r: SampleRecord) -> None:
        now = time.perf_counter()
        if ((r.k + 1) % self.every == 0 or now - self.last >= self.seconds) and now - self.last >= 10 * self.cost:
            for target in self.targets:
                target.flush()
            self.cost = time.perf_counter() - now
            self.last = time.perf_counter()


class CallbackObserver(Observer):
    """``callback(k)`` after each completed sample (benchmarks, monitoring)."""

    name = "callback"

    def __init__(self, callback: Callable[[int], None]):
        self.callback = callback

    def on_sample(self, r: SampleRecord) -> None:
        self.callback(r.k)
