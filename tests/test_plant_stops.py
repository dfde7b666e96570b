"""Hard joint stops of the plant and what the loop learns from (issue 20, item 5).

A real arm does not spin through its limits: the plant puts an angle beyond a limit back on it
after every RK4 step and zeroes the velocity into the stop (inelastic), the same way in the
torch and the pinocchio backends, and counts the periods each joint spends on a stop. The
adaptation never learns from a transition whose measurement was rejected or whose input the
plant clipped.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.controller import Measurement
from nnmpc.robot import Plant, RobotConfigError, build_robot
from nnmpc.robot.backends import pinocchio_available
from nnmpc.runner import CONF_DIR

F64 = torch.float64
BACKENDS = ["torch", pytest.param("pinocchio", marks=pytest.mark.skipif(not pinocchio_available(),
                                                                        reason="pinocchio not installed"))]


def _drive_into_stop(backend: str, stops: bool = True, periods: int = 9) -> Plant:
    """The paper arm's joint 4 driven at +24 V from rest at 0 rad toward its upper limit
    2.967 rad (reached in the sixth period of 0.5 s: the motor's time constant is 3.3 s) and
    held against it for three more."""
    plant = Plant(build_robot(), batch_size=2, backend=backend, joint_stops=stops)
    u = torch.tensor([[0.0, 0.0, 0.0, 24.0], [0.0, 0.0, 0.0, 0.0]], dtype=F64)
    for _ in range(periods):
        plant.step(u)
    return plant


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_joint_driven_into_its_limit_stops_there_and_is_counted(backend):
    plant = _drive_into_stop(backend)
    upper = float(plant.robot.description.upper[3])
    assert plant.theta[0, 3].item() == upper  # on the stop, exactly
    assert plant.theta_dot[0, 3].item() == 0.0  # pressed into it: no velocity
    # the stop was reached in the sixth period (2.69 rad after five) and held since
    assert plant.stop_count[0].tolist() == [0, 0, 0, 4]
    assert plant.stop_count[1].tolist() == [0, 0, 0, 0]  # the other robot never touched one
    assert bool((plant.theta <= plant.robot.description.upper).all())
    # every RK4 node of the last period is on the stop too
    assert bool((plant.substep_theta[0, :, 3] == upper).all())


@pytest.mark.skipif(not pinocchio_available(), reason="pinocchio not installed")
def test_torch_and_pinocchio_stop_alike():
    a, b = _drive_into_stop("torch"), _drive_into_stop("pinocchio")
    torch.testing.assert_close(a.theta, b.theta, atol=1e-10, rtol=0)
    torch.testing.assert_close(a.theta_dot, b.theta_dot, atol=1e-9, rtol=0)
    assert torch.equal(a.stop_count, b.stop_count)


def test_without_stops_the_joint_spins_through_its_limit():
    plant = _drive_into_stop("torch", stops=False)
    assert plant.theta[0, 3].item() > float(plant.robot.description.upper[3]) + 3.0  # 6.27 rad
    assert int(plant.stop_count.sum()) == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_velocity_back_inside_is_kept(backend):
    """Inelastic, not sticky: reversing the input leaves the stop at once."""
    plant = _drive_into_stop(backend)
    upper = float(plant.robot.description.upper[3])
    plant.step(torch.tensor([[0.0, 0.0, 0.0, -24.0], [0.0, 0.0, 0.0, 0.0]], dtype=F64))
    assert plant.theta[0, 3].item() < upper - 0.05 and plant.theta_dot[0, 3].item() < 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_lower_stop_too(backend):
    plant = Plant(build_robot(), backend=backend)
    for _ in range(6):
        plant.step(torch.tensor([[0.0, 0.0, -24.0, 0.0]], dtype=F64))
    assert plant.theta[0, 2].item() == float(plant.robot.description.lower[2])
    assert plant.theta_dot[0, 2].item() == 0.0 and plant.stop_count[0, 2].item() >= 1


def test_stops_are_the_revolute_limits_and_the_switch_is_checked():
    robot = build_robot("panda")
    plant = Plant(robot, backend="torch")
    assert plant.stops is not None
    assert torch.equal(plant.stops.lower, robot.description.lower)
    assert torch.equal(plant.stops.upper, robot.description.upper)
    assert Plant(robot, backend="torch", joint_stops=False).stops is None
    with pytest.raises(RobotConfigError, match="plant.joint_stops: must be true or false"):
        Plant(robot, joint_stops="yes")  # type: ignore[arg-type]


def test_reset_clears_the_stop_count():
    plant = _drive_into_stop("torch")
    plant.reset()
    assert int(plant.stop_count.sum()) == 0


# ----------------------------------------------------------------------------- what is learned from
def _controller():
    from hydra.utils import instantiate

    from nnmpc.sim.build import build_controller

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=rectangle_static", "scenario.duration=6",
                                           "logger.enabled=false"])
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario)
    plant = Plant(robot, sample_time=cfg.sample_time, theta0=torch.tensor(list(scenario.theta0), dtype=F64))
    return build_controller(cfg, robot, [scenario], plant), plant


def _weights(ctrl) -> list[torch.Tensor]:
    return [p.detach().clone() for p in ctrl.model.adaptable_parameters()]


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_no_adaptation_on_a_rejected_measurement():
    ctrl, plant = _controller()
    for _ in range(4):
        plant.step(ctrl.step(Measurement(plant.time, plant.theta.clone())).u)
    before = _weights(ctrl)
    spiked = plant.theta.clone()
    spiked[0, 2] += 5.0  # beyond the measurement gate (2 rad)
    step = ctrl.step(Measurement(plant.time, spiked))
    assert bool(step.held[0]) and int(step.adapt_skipped[0]) == 4
    assert any("adaptation skipped 4 rows (measurement rejected)" in e for _, e in step.events)
    assert _same(before, _weights(ctrl))  # nothing learned from it
    plant.step(step.u)
    step = ctrl.step(Measurement(plant.time, plant.theta.clone()))  # its transition has the held sample
    assert _same(before, _weights(ctrl)) and not bool(step.held[0])
    plant.step(step.u)
    plant.step(ctrl.step(Measurement(plant.time, plant.theta.clone())).u)
    ctrl.step(Measurement(plant.time, plant.theta.clone()))
    assert not _same(before, _weights(ctrl))  # three valid measurements again: learning resumes


def test_no_adaptation_on_a_transition_whose_input_was_clipped(monkeypatch):
    ctrl, plant = _controller()
    for _ in range(4):
        plant.step(ctrl.step(Measurement(plant.time, plant.theta.clone())).u)
    solve = ctrl.solver.solve

    def too_large(problem, plan):  # a solver (or a caller) breaking the ±u_max contract once
        out = solve(problem, plan)
        return dataclasses.replace(out, u=torch.full_like(out.u, 30.0))

    monkeypatch.setattr(ctrl.solver, "solve", too_large)
    step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
    monkeypatch.setattr(ctrl.solver, "solve", solve)
    plant.step(step.u)
    assert plant.clip_count.sum().item() == 4
    before = _weights(ctrl)
    step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
    assert int(step.adapt_skipped[0]) == 4 and _same(before, _weights(ctrl))
    assert any("input clipped by the plant" in e for _, e in step.events)
