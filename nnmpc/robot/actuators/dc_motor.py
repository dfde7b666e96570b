"""Geared DC motors with the armature inductance neglected: the paper's eq. [12] (docs/model.md#eq-12).

Per joint i, with gear ratio R = θ/θ_m:

    (J_m + R² M(θ)) θ̈ + (B_m + K_E K_T / R_a) θ̇ + R² (C + G + D) = R (K_T / R_a) V

Divided by R² this is the actuator form of :mod:`nnmpc.robot.actuators.base` with input V (volts),
input gain K_T / (R_a R), damping (B_m + K_E K_T / R_a) / R² and armature J_m / R² (the rotor
inertia reflected through the gear). A motor gain factor scales K_T in the drive term.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch

from nnmpc.robot.actuators.base import Actuator
from nnmpc.robot.config import check_keys, per_joint
from nnmpc.robot.description import SerialChainDescription
from nnmpc.robot.errors import RobotConfigError


@dataclass(frozen=True)
class MotorParameters:
    """DC motor and gear constants, one value per joint (Table II).

    R_a: armature resistance Ω; K_E: back-EMF constant V s/rad; K_T: torque constant N m/A;
    B_m: motor viscous friction N m s/rad; J_m: rotor inertia kg m²; gear_ratios: R = θ/θ_m.
    """

    R_a: tuple[float, ...]
    K_E: tuple[float, ...]
    K_T: tuple[float, ...]
    B_m: tuple[float, ...]
    J_m: tuple[float, ...]
    gear_ratios: tuple[float, ...]


class DCMotor(Actuator):
    """DC motors, input voltage V bounded by ``v_max`` per joint.

    Args:
        motors: the per-joint constants.
        v_max: (n,) voltage bounds, V.
    """

    input_name = "voltage"
    input_unit = "V"
    input_symbol = "V"
    OPTIONS = ("v_max", "gear_ratios", "R_a", "K_E", "K_T", "B_m", "J_m")

    gear_ratio: torch.Tensor

    def __init__(self, motors: MotorParameters, v_max: list[float]):
        f64 = torch.float64
        R = torch.tensor(motors.gear_ratios, dtype=f64)
        R_a, K_E, K_T, B_m, J_m = (torch.tensor(v, dtype=f64) for v in
                                   (motors.R_a, motors.K_E, motors.K_T, motors.B_m, motors.J_m))
        super().__init__(u_max=v_max, input_gain=K_T / (R_a * R), damping=(B_m + K_E * K_T / R_a) / R**2,
                         armature=J_m / R**2)
        self.motors = motors
        self.register_buffer("gear_ratio", R)

    @classmethod
    def from_config(cls, description: SerialChainDescription, key: str = "robot.actuator",
                    **options: Any) -> DCMotor:
        """Options (each a scalar, a list per joint or {joint: value}): ``v_max`` V > 0,
        ``gear_ratios`` non-zero, ``R_a`` Ω > 0, ``K_E`` V s/rad ≥ 0, ``K_T`` N m/A > 0,
        ``B_m`` N m s/rad ≥ 0, ``J_m`` kg m² > 0. All are required."""
        check_keys(options, cls.OPTIONS, key)
        missing = [k for k in cls.OPTIONS if options.get(k) is None]
        if missing:
            raise RobotConfigError(f"{key}: dc_motor needs {missing}")
        names = description.joint_names
        positive = {"v_max", "R_a", "K_T", "J_m"}
        vals = {k: per_joint(options[k], names, f"{key}.{k}", positive=k in positive, nonnegative=k in ("K_E", "B_m"),
                             nonzero=k == "gear_ratios") for k in cls.OPTIONS}
        motors = MotorParameters(**{k: tuple(vals[k]) for k in ("R_a", "K_E", "K_T", "B_m", "J_m", "gear_ratios")})
        return cls(motors, vals["v_max"])

    def constants(self) -> dict[str, Any]:
        motors = {k: list(v) for k, v in asdict(self.motors).items()}
        return {"type": "dc_motor", "v_max": self.u_max.tolist(), **motors}
