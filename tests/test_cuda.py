"""CPU against CUDA (issue 23): the default solver and a short campaign give the same results on
a GPU as on the CPU, to round-off amplified by the closed loop. Skipped where CUDA is absent."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import ProjectedGaussNewton
from nnmpc.predictors.checkpoint import load_default_predictor
from nnmpc.robot import build_robot
from nnmpc.runner import CONF_DIR
from nnmpc.sim.campaign import draw_scenarios
from nnmpc.sim.closed_loop import run_closed_loop

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
F64 = torch.float64
T = 0.5


def _problems(robot, b: int, device: str) -> MPCProblem:
    g = torch.Generator().manual_seed(0)
    th = torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=F64) + 0.3 * torch.randn(b, 4, generator=g, dtype=F64)
    desired = robot.kinematics.ee_position(th)[:, None] + 0.05 * torch.randn(b, 5, 3, generator=g, dtype=F64)
    sph = torch.tensor([0.35, 0.0, 0.25], dtype=F64) + 0.2 * torch.randn(b, 5, 1, 3, generator=g, dtype=F64)
    obs = Obstacles(sph, torch.tensor([0.1], dtype=F64), torch.tensor([[[0.3, -0.2, 0.2]]], dtype=F64),
                    torch.tensor([[0.07] * 3], dtype=F64))
    p = MPCProblem(th, th - 0.02 * torch.randn(b, 4, generator=g, dtype=F64), desired, obs,
                   torch.zeros(b, 4, dtype=F64))
    moved = Obstacles(*(x.to(device) for x in (obs.sphere_centers, obs.sphere_radii, obs.box_centers,
                                                obs.box_half_extents)))
    return MPCProblem(p.theta.to(device), p.theta_prev.to(device), p.desired.to(device), moved, p.u_prev.to(device))


def test_batched_solves_agree_on_cpu_and_cuda():
    """64 distinct problems solved by pgn on each device: the same plans to 1e-6 V (float64; the
    devices reduce in different orders) and the same costs to 1e-9 relative."""
    robot = build_robot()
    model = load_default_predictor(dtype=F64, robot=robot, sample_time=T)
    results = {}
    for device in ("cpu", "cuda"):
        obj = MPCObjective(model, robot.kinematics, paper_cost(CostContext.of(robot, T)), 5, 2).to(device)
        solver = ProjectedGaussNewton(obj, robot.u_max.to(device)).to(device)
        results[device] = solver.solve(_problems(robot, 64, device))
    cpu, gpu = results["cpu"], results["cuda"]
    assert not bool(cpu.fallback.any()) and not bool(gpu.fallback.any())
    np.testing.assert_allclose(gpu.plan.cpu().numpy(), cpu.plan.numpy(), rtol=0, atol=1e-6)
    np.testing.assert_allclose(gpu.cost.cpu().numpy(), cpu.cost.numpy(), rtol=1e-9)


def test_a_campaign_on_cuda_is_the_campaign_on_the_cpu(tmp_path):
    """Four robots of campaign_s2 for 12 s (past the 10 s hold) with campaign.device=cuda and
    =cpu (model, solver, adaptation and forecasts on the device; the plant on the CPU): the joint
    angles agree to 1e-6 rad, the inputs to 1e-4 V, the RMSEs to 1e-6 relative."""
    series = {}
    for device in ("cpu", "cuda"):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose("config", overrides=["experiment=campaign_s2", "campaign.robots=4", "scenario.duration=12",
                                               f"campaign.device={device}", "logger.enabled=false", "progress=false"])
        metrics = run_closed_loop(cfg, tmp_path / device, progress=False, scenarios=draw_scenarios(cfg, range(4)))
        series[device] = (dict(np.load(tmp_path / device / "timeseries.npz")), metrics)
    (tc, mc), (tg, mg) = series["cpu"], series["cuda"]
    np.testing.assert_allclose(tg["theta"], tc["theta"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(tg["u"], tc["u"], rtol=0, atol=1e-4)
    for rc, rg in zip(mc["robots"], mg["robots"], strict=True):
        assert rg["tracking_rmse_m"] == pytest.approx(rc["tracking_rmse_m"], rel=1e-6)
