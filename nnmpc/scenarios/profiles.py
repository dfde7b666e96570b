"""Open-loop input profiles: functions of time giving the commanded inputs (motor voltages, torques)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from hydra.utils import instantiate

from nnmpc.errors import ConfigError
from nnmpc.params import checked, gt, interval


class StepVoltageProfile:
    """Piecewise-constant voltages: row i applies from ``times[i]`` to ``times[i+1]``.

    Args:
        times: (S,) increasing start times, s; the first must be 0.
        voltages: (S, n) volts.
    """

    def __init__(self, times: Sequence[float], voltages: Sequence[Sequence[float]]):
        self.times = np.asarray(times, dtype=np.float64)
        self.voltages = np.asarray(voltages, dtype=np.float64)
        if self.times.ndim != 1 or self.times.size == 0 or self.times[0] != 0.0:
            raise ConfigError(f"profile.times: must be a non-empty list starting at 0, got {list(times)}")
        if np.any(np.diff(self.times) <= 0):
            raise ConfigError(f"profile.times: must be strictly increasing, got {list(times)}")
        if self.voltages.ndim != 2 or self.voltages.shape[0] != self.times.size:
            raise ConfigError(f"profile.voltages: expected ({self.times.size}, n_joints) values, "
                             f"got shape {self.voltages.shape}")

    @property
    def n_joints(self) -> int:
        return int(self.voltages.shape[1])

    def __call__(self, t: float) -> np.ndarray:
        """Voltages (n,) V at time t (s)."""
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        return self.voltages[max(i, 0)]


class RandomInputProfile:
    """Seeded random piecewise-constant inputs, uniform in ±amplitude·u_max per joint, each level
    held ``hold`` s: any arm (``u_max`` (n,) in the robot's input units: V, N m), filled in from the
    robot by :func:`build_profile`.

    Args:
        u_max: (n,) the robot's input bounds.
        amplitude: fraction of u_max in (0, 1] (1: the full range, ±24 V for the paper's arm).
        hold: s each level is held.
        seed: the generator's seed.
    """

    @checked("profile.")
    def __init__(self, u_max: Sequence[float],
                 amplitude: Annotated[float, interval(0, 1, "a fraction of u_max in (0, 1]", hi_open=False)] = 1.0,
                 hold: Annotated[float, gt(0, "s")] = 2.0, seed: int = 0):
        self.bound = float(amplitude) * np.asarray(u_max, dtype=np.float64).reshape(-1)
        self.hold, self.seed = float(hold), int(seed)
        self._levels = np.zeros((0, self.bound.size))
        self._rng = np.random.default_rng(self.seed)

    @property
    def n_joints(self) -> int:
        return int(self.bound.size)

    def __call__(self, t: float) -> np.ndarray:
        """Inputs (n,) at time t (s)."""
        i = int(t // self.hold)
        while self._levels.shape[0] <= i:
            self._levels = np.vstack([self._levels, self._rng.uniform(-self.bound, self.bound)])
        return self._levels[i]


def build_profile(profile_cfg: Any, robot: Any) -> Any:
    """The open loop's input profile from ``cfg.profile``: a partial one (``_partial_: true``,
    e.g. :class:`RandomInputProfile`) gets the robot's ``u_max``."""
    profile = instantiate(profile_cfg)
    if isinstance(profile, functools.partial):
        profile = profile(u_max=robot.u_max.tolist())
    return profile
