"""Open-loop voltage profiles: functions of time giving the commanded motor voltages."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nnmpc.errors import ConfigError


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


class RandomVoltageProfile:
    """Seeded random piecewise-constant voltages, uniform in ±amplitude, each held ``hold`` s."""

    def __init__(self, amplitude: float = 24.0, hold: float = 2.0, seed: int = 0, n_joints: int = 4):
        if not amplitude >= 0:
            raise ConfigError(f"profile.amplitude: must be >= 0, got {amplitude}")
        if not hold > 0:
            raise ConfigError(f"profile.hold: must be > 0, got {hold}")
        self.amplitude, self.hold, self.seed, self._n = float(amplitude), float(hold), int(seed), int(n_joints)
        self._levels = np.zeros((0, self._n))
        self._rng = np.random.default_rng(self.seed)

    @property
    def n_joints(self) -> int:
        return self._n

    def __call__(self, t: float) -> np.ndarray:
        i = int(t // self.hold)
        while self._levels.shape[0] <= i:
            self._levels = np.vstack([self._levels, self._rng.uniform(-self.amplitude, self.amplitude, self._n)])
        return self._levels[i]
