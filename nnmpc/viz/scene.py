"""What a closed-loop run logs to its Rerun recording: the static scene once, then each sample
(entity layout: see :mod:`nnmpc.viz.rerun_logger`). Robot ``b`` of the batch is drawn."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from nnmpc.controller import ControlStep
from nnmpc.scenarios import Scenario

__all__ = ["log_sample", "log_static_scene"]


def log_static_scene(logger: Any, scenario: Scenario) -> None:
    """The desired path and the static boxes, once."""
    logger.log_desired_path(scenario.desired_path_points())
    for name, box in scenario.box_list:
        logger.log_box(name, box.center, box.half_extents)


def log_sample(logger: Any, k: int, t: float, kinematics: Any, theta: torch.Tensor, theta_dot: torch.Tensor,
               ee: torch.Tensor, desired: np.ndarray, tracking_error: float, clearance: float, step: ControlStep,
               scenario: Scenario, b: int = 0) -> None:
    """One sample of robot ``b``: theta, theta_dot (n,), ee (3,) and desired (3,) of that robot."""
    logger.set_step(k, t)
    with torch.no_grad():
        logger.log_robot(kinematics.capsule_segments(theta[None])[0], kinematics.capsule_radii, ee)
    logger.log_point("world/desired/point", desired)
    for s, pos in zip(scenario.sphere_list, scenario.sphere_positions(t), strict=True):
        if np.isfinite(pos).all():
            logger.log_sphere(s.name, pos, s.radius)
    logger.log_strip("world/prediction/ee", step.solve.prediction.ee[b])
    if step.object_forecast is not None:
        names = [s.name for s in scenario.sphere_list] + (["target"] if scenario.target_is_moving_object else [])
        for i, name in enumerate(names):
            logger.log_strip(f"world/prediction/{name}", step.object_forecast[b, :, i], color=(230, 120, 230))
    ete = float(step.ete[b])
    logger.log_scalars("tracking", {"D_P": tracking_error})
    logger.log_scalars("clearance", {"true": clearance if math.isfinite(clearance) else np.nan,
                                     "predicted_min": float(step.solve.prediction.clearance[b].min())})
    logger.log_scalars("voltage", {"u": step.u[b]})
    logger.log_scalars("joints", {"theta": theta})
    logger.log_scalars("joint_velocity", {"theta_dot": theta_dot})
    logger.log_scalars("solver", {"solve_ms": 1e3 * step.solve.solve_time})
    logger.log_scalars("prediction", {"one_step_error": math.nan if math.isnan(ete) else math.sqrt(ete)})
    logger.log_scalars("lyapunov", {"EtE": ete, "V_star": float(step.v_star[b])})
