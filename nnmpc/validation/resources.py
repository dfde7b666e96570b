"""Upper bounds of the sizes that multiply into memory and time: ``mpc.horizon``,
``plant.substeps``, ``solver.multi_start`` against fixed caps, and the run's memory against what
this machine has available (which bounds ``campaign.robots`` and the duration). Each message
gives what the value would need.
"""

from __future__ import annotations

import os

from omegaconf import DictConfig

from nnmpc.params import bad, is_int, is_number
from nnmpc.scenarios.grid import n_samples
from nnmpc.validation.keys import is_seq, select

MAX_HORIZON = 1000
"""The longest prediction horizon N_P (samples): the solver's work per sample grows with N_P and
its curvature with N_P**2 (200 times the paper's N_P = 5)."""
MAX_SUBSTEPS = 10_000
"""The most RK4 steps per sample period (1000 times the default 10)."""
MAX_MULTI_START = 1024
"""The most solver starts per problem (each start is a full solve per sample)."""


def max_threads() -> int:
    """The most torch threads a run may use: the machine's CPUs (more only oversubscribe them;
    100000 exhausts the process's threads)."""
    return max(1, os.cpu_count() or 1)


def available_memory() -> int | None:
    """Bytes of memory this machine has available now (``MemAvailable``), None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def _g(n: int) -> str:
    """An integer as ``%g`` (``1e+09``), however large."""
    return f"{n:g}" if n < 10**300 else f"1e+{len(str(n)) - 1}"


def _duration(seconds: float) -> str:
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def _positive_int(cfg: DictConfig, key: str, default: int) -> int | None:
    present, value = select(cfg, key)
    if not present or value is None:
        return default
    return int(value) if is_int(value) and value >= 1 else None


def resource_problems(cfg: DictConfig, n: int | None, T: float | None) -> list[str]:
    """Upper bounds of the sizes that multiply into memory and time: ``mpc.horizon``,
    ``plant.substeps``, ``solver.multi_start`` against fixed caps, and the run's memory (time
    series, solver rows, plant nodes) against what this machine has available, which bounds
    ``campaign.robots`` and the duration. Each message gives what the value would need."""
    errors: list[str] = []
    H = _positive_int(cfg, "mpc.horizon", 1)  # absent keys (a partial config): the smallest sizes
    N_C = _positive_int(cfg, "mpc.control_horizon", 1) or 1
    sub = _positive_int(cfg, "plant.substeps", 1)
    S = _positive_int(cfg, "solver.multi_start", 1)
    robots = _positive_int(cfg, "campaign.robots", 1)
    shards = _positive_int(cfg, "campaign.shards", 1) or 1
    if None in (H, sub, S, robots):
        return errors  # a bad value reported by its own rule
    assert H is not None and sub is not None and S is not None and robots is not None
    shown = {"H": H, "sub": sub, "S": S, "robots": robots}
    H, sub, S, robots = (min(x, 10**30) for x in (H, sub, S, robots))  # estimates only: floats stay finite
    nj = n or 1
    B = -(-robots // shards)
    factors = select(cfg, "solver.damping_factors")[1]
    D = len(factors) if is_seq(factors) and len(factors) else 1
    closed = cfg.get("job", "closed_loop") == "closed_loop"
    duration = select(cfg, "scenario.duration" if closed else "duration")[1]
    K = n_samples(float(duration), T) if is_number(duration) and T is not None and duration > 0 else 1
    series = 16.0 * B * K * (nj * (9 + H) + 24)                  # history and its saved copy, float64
    solver = 32.0 * B * S * D * H * nj * (N_C * nj + 16) + 8.0 * H * H  # rows' predictions, Jacobians, curvature
    plant = 32.0 * B * (sub + 1) * nj                            # angles, velocities at every RK4 node
    steps = float(B) * K * sub
    if H > MAX_HORIZON:
        errors.append(bad("mpc.horizon", shown["H"],
                           f"an integer in 1..{MAX_HORIZON} (N_P, samples); N_P = {_g(shown['H'])} would need about "
                           f"{_bytes(solver)} for the solver's predictions and curvature, and time per sample in "
                           "proportion"))
    if sub > MAX_SUBSTEPS:
        errors.append(bad("plant.substeps", shown["sub"],
                           f"an integer in 1..{MAX_SUBSTEPS} (RK4 steps per sample); {_g(shown['sub'])} would need "
                           f"about {_bytes(plant)} for the plant's nodes and {steps:.3g} RK4 steps in all (about "
                           f"{_duration(steps * 1e-5)} at 10 us each)"))
    if S > MAX_MULTI_START:
        errors.append(bad("solver.multi_start", shown["S"],
                           f"an integer in 1..{MAX_MULTI_START} (starts per problem); {_g(shown['S'])} starts would "
                           f"need about {_bytes(solver)} for the solver's {B * S * D:.3g} rows"))
    if closed and (H > MAX_HORIZON or sub > MAX_SUBSTEPS or S > MAX_MULTI_START):
        return errors
    avail = available_memory()
    total = series + plant + (solver if closed else 0.0)
    if avail is None or total <= avail:
        return errors
    per_robot = total / B
    most = max(0, int(avail // per_robot)) * shards
    parts = f"time series {_bytes(series)}, solver {_bytes(solver if closed else 0)}, plant {_bytes(plant)}"
    need = f"about {_bytes(total)} of memory ({parts}); this machine has {_bytes(avail)} available"
    if robots > 1:
        per_shard = _g(-(-shown["robots"] // shards))
        errors.append(bad("campaign.robots", shown["robots"],
                           f"at most {most} robots here ({per_shard} robots per shard would need {need}; "
                           "campaign.shards splits a campaign over processes)"))
    else:
        key = "scenario.duration" if closed else "duration"
        errors.append(bad(key, duration, f"a run that fits in memory: {K:g} samples would need {need}"))
    return errors
