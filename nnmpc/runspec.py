"""The run's shape, built once from the robot and the config and passed down: :class:`RunSpec`.

Nothing below the runner assumes the paper's arm: the joint count and the input bound come from
the robot's description, the sample time T and the horizons N_P, N_C from the config (whose
defaults are the robot's, ``conf/robot/*.yaml``). The ranges of ``sample_time``,
``mpc.horizon`` and ``mpc.control_horizon`` are stated here, once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any

from nnmpc.params import Rule, check_fields, gt, int_ge, is_int, problems


def _control_horizon_ok(n_c: Any, n_p: Any) -> bool:
    """1 <= N_C <= N_P (not judged while N_P itself is invalid)."""
    return not (is_int(n_p) and n_p >= 1) or (is_int(n_c) and 1 <= n_c <= n_p)


CONTROL_HORIZON = Rule(_control_horizon_ok, "an integer with 1 <= N_C <= N_P ({other})", relative="horizon")


@dataclass(frozen=True)
class RunSpec:
    """n joints, the sample time T (s), the prediction and control horizons N_P, N_C (samples)
    and the input bound u_max (n,) (V for DC motors, N m for torques) of one run."""

    n_joints: int
    sample_time: Annotated[float, gt(0, "s")]
    horizon: Annotated[int, int_ge(1)]
    control_horizon: Annotated[int, CONTROL_HORIZON]
    u_max: tuple[float, ...]

    def __post_init__(self) -> None:
        check_fields(self)

    @classmethod
    def of(cls, robot: Any, sample_time: float, horizon: int, control_horizon: int) -> RunSpec:
        """The spec of ``robot`` (its ``n_joints`` and ``u_max``) run at T, N_P, N_C."""
        u_max = robot.u_max
        values: Sequence[float] = u_max.tolist() if hasattr(u_max, "tolist") else list(u_max)
        return cls(int(robot.n_joints), float(sample_time), int(horizon), int(control_horizon),
                   tuple(float(u) for u in values))

    @classmethod
    def from_config(cls, cfg: Any, robot: Any) -> RunSpec:
        """The spec of a run config (``sample_time``, ``mpc.horizon``, ``mpc.control_horizon``)."""
        return cls.of(robot, cfg.sample_time, cfg.mpc.horizon, cfg.mpc.control_horizon)

    @staticmethod
    def sample_time_problems(sample_time: Any, prefix: str = "") -> list[str]:
        """``sample_time``'s message when it is bad (none when it is not); ``prefix``: the node
        it is given in (``plant.``)."""
        return problems(RunSpec, {"sample_time": sample_time}, prefix)

    @staticmethod
    def horizon_problems(horizon: Any, control_horizon: Any) -> list[str]:
        """The messages of bad ``mpc.horizon`` (N_P) and ``mpc.control_horizon`` (N_C)."""
        return problems(RunSpec, {"horizon": horizon, "control_horizon": control_horizon}, "mpc.")

    @staticmethod
    def config_problems(sample_time: Any, horizon: Any, control_horizon: Any) -> list[str]:
        """One message per bad value of the config keys a spec is built from, named as typed."""
        return RunSpec.sample_time_problems(sample_time) + RunSpec.horizon_problems(horizon, control_horizon)
