"""Build the pieces of a run from its config: the controller side from ``cfg``'s groups."""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.controller import NeuroPredictiveController
from nnmpc.mpc.costs import CostContext, build_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.robot import Plant
from nnmpc.robot.arm import ActuatedArm
from nnmpc.scenarios import Scenario
from nnmpc.sim.world import control_task

__all__ = ["build_controller"]


def build_controller(cfg: DictConfig, robot: ActuatedArm, scenarios: Sequence[Scenario],
                     plant: Plant | None = None, device: torch.device | str = "cpu") -> NeuroPredictiveController:
    """The controller of ``len(scenarios)`` robots for ``cfg``: the model (one adapted instance
    per robot), its adaptation, the object forecaster, the cost bound to the robot, the solver,
    the disturbance estimator and the task, every tensor on ``device`` (``campaign.device``).
    ``plant`` is only handed to the oracle model (an ablation that reads the true state)."""
    sample_time = float(cfg.sample_time)
    batch = len(scenarios)
    device = torch.device(device)
    model = instantiate(cfg.model, _convert_="all")(robot=robot, sample_time=sample_time, plant=plant)
    if batch > 1 and hasattr(model, "expand"):
        model = model.expand(batch)
    kinematics = robot.kinematics
    if device.type != "cpu":  # the robot's own kinematics stay where the world uses them
        model = model.to(device)
        kinematics = copy.deepcopy(kinematics).to(device)
    params = model.adaptable_parameters()
    adaptation = instantiate(cfg.adaptation, _convert_="all")(params=params) if params else None
    forecaster = instantiate(cfg.object_predictor, _convert_="all") if scenarios[0].n_objects else None
    cost_cfg = {str(k): v for k, v in OmegaConf.to_container(cfg.cost, resolve=True).items()}  # type: ignore[union-attr]
    cost = build_cost(cost_cfg, CostContext.of(robot, sample_time)).to(device)
    objective = MPCObjective(model, kinematics, cost, int(cfg.mpc.horizon), int(cfg.mpc.control_horizon))
    solver = instantiate(cfg.solver, _convert_="all")(objective, u_max=robot.u_max.to(device))
    if isinstance(solver, torch.nn.Module) and device.type != "cpu":
        solver = solver.to(device)  # its own buffers (trust-radius factors, bounds)
    ctrl = dict(cfg.get("controller") or {})
    guard = instantiate(cfg.guard, _convert_="all") if cfg.get("guard") is not None else None
    return NeuroPredictiveController(solver, control_task(scenarios, sample_time, device=device), adaptation,
                                     forecaster, instantiate(cfg.disturbance, _convert_="all"), guard=guard, **ctrl)
