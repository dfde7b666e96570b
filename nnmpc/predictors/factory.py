"""The prediction models of ``conf/model/`` (Hydra partials completed at run time)."""

from __future__ import annotations

from pathlib import Path

import torch

from nnmpc.predictors.checkpoint import load_checkpoint, robot_checkpoint_path
from nnmpc.predictors.hybrid import HybridPredictor
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.predictors.oracle import OraclePredictor
from nnmpc.robot import Plant
from nnmpc.robot.arm import ActuatedArm

__all__ = ["hybrid_model", "learned_model", "oracle_model"]


def learned_model(robot: ActuatedArm, sample_time: float, plant: Plant | None = None, checkpoint: str | None = None,
                  target: str | None = None, n_instances: int = 1, dtype: torch.dtype = torch.float64,
                  kind: str = "learned") -> JointMLPPredictor:
    """``model=learned``: the pretrained joint predictor, the robot's packaged checkpoint
    (``checkpoints/<robot name>.pt``, refused with how to train one where there is none) unless one
    is named, checked against the robot's description and the sample time (the plant is not used),
    with ``n_instances`` output layers (one per robot, each adapted on its own). ``kind`` labels
    the run's settings."""
    path = Path(checkpoint) if checkpoint else robot_checkpoint_path(robot)
    model, _ = load_checkpoint(path, robot, sample_time, n_instances=n_instances, dtype=dtype, target=target)
    return model


def oracle_model(robot: ActuatedArm, sample_time: float, plant: Plant | None = None, substeps: int = 2,
                 kind: str = "oracle") -> OraclePredictor:
    """``model=oracle``: the true dynamics, reading the plant's true state and parameters."""
    return OraclePredictor(robot, sample_time=sample_time, substeps=substeps).attach(plant)


def hybrid_model(robot: ActuatedArm, sample_time: float, plant: Plant | None = None, hidden: int = 16,
                 substeps: int = 1, seed: int = 0, velocity_iterations: int = 3, velocity_scale: float = 0.5,
                 n_instances: int = 1, dtype: torch.dtype = torch.float64, kind: str = "hybrid",
                 residual_inputs: str = "state_input") -> HybridPredictor:
    """``model=hybrid``: the nominal arm from its URDF (RK4) plus a residual MLP per joint whose
    output layers start at zero (:mod:`nnmpc.predictors.hybrid`); the plant is not used (the
    velocity is estimated from the measured angles and the last input)."""
    return HybridPredictor(robot, sample_time, hidden=hidden, substeps=substeps, n_instances=n_instances, seed=seed,
                           velocity_iterations=velocity_iterations, velocity_scale=velocity_scale,
                           residual_inputs=residual_inputs, dtype=dtype)
