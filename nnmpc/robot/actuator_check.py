"""Actuator check: can the actuators hold the arm against gravity? (docs/model.md#s4)"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch

from nnmpc.robot.arm import ActuatedArm

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ActuatorReport:
    """Per joint: the largest |gravity torque| met over the sampled joint space and the largest
    actuator torque at the joint (the DC motor's stall torque, the torque source's bound), both
    N m, and whether the actuator can hold it."""

    joint_names: tuple[str, ...]
    max_gravity_torque: tuple[float, ...]
    max_joint_torque: tuple[float, ...]

    @property
    def insufficient(self) -> tuple[str, ...]:
        return tuple(n for n, g, s in zip(self.joint_names, self.max_gravity_torque, self.max_joint_torque, strict=True)
                     if g > s)

    @property
    def ok(self) -> bool:
        return not self.insufficient

    def messages(self) -> list[str]:
        return [f"joint {n}: gravity torque up to {g:.1f} N m exceeds the actuator's maximum torque {s:.1f} N m"
                for n, g, s in zip(self.joint_names, self.max_gravity_torque, self.max_joint_torque, strict=True)
                if g > s]


def check_actuators(robot: ActuatedArm, link_masses: torch.Tensor | None = None, samples: int = 4096,
                    seed: int = 0, warn: bool = True) -> ActuatorReport:
    """Sample the joint space within its limits and compare the worst gravity torque of each
    joint with the actuator's maximum joint torque (K_T V_max / (R_a R) for a DC motor, the
    effort bound for a torque source).

    Args:
        robot: the arm.
        link_masses: (n,) link masses in kg (e.g. with S4's payload); default: the robot's.
        samples: number of random configurations (plus the all-zero, fully stretched one).
        warn: log a warning naming each joint that cannot be held.
    """
    d = robot.description
    gen = torch.Generator().manual_seed(seed)
    lo, hi = d.lower.clamp(min=-torch.pi), d.upper.clamp(max=torch.pi)
    q = lo + (hi - lo) * torch.rand(samples, d.n_joints, generator=gen, dtype=torch.float64)
    q = torch.cat([torch.zeros(1, d.n_joints, dtype=torch.float64), q])
    masses = robot.link_masses if link_masses is None else torch.as_tensor(link_masses, dtype=torch.float64)
    with torch.no_grad():
        g = robot.dynamics.gravity(q.to(robot.link_masses.dtype), masses).abs().amax(0)
    report = ActuatorReport(d.joint_names, tuple(g.tolist()), tuple(robot.max_joint_torque().tolist()))
    if warn:
        for msg in report.messages():
            log.warning("actuator check: %s", msg)
    return report
