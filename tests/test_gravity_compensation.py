"""Torque interfaces on top of the robot's own gravity compensation (``robot.actuator.
gravity_compensation``, the Panda's and the UR5's configs): u = 0 holds the arm; a mass change is a
load the compensation does not know; torch and pinocchio plants agree; the option is validated and
is part of the checkpoint signature."""

from __future__ import annotations

import pytest
import torch

from nnmpc.predictors.checkpoint import robot_signature
from nnmpc.robot import Plant, RobotConfigError, build_robot

F64 = torch.float64


def _arm(name: str, on: bool = True):
    return build_robot(name, actuator={"type": "torque", "gravity_compensation": on})


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_zero_command_holds_the_arm_and_equals_the_uncompensated_arm_plus_gravity(name):
    comp, plain = _arm(name, True), _arm(name, False)
    g = torch.Generator().manual_seed(0)
    lo, hi = comp.description.lower, comp.description.upper
    q = lo + (hi - lo) * torch.rand(5, comp.n_joints, generator=g, dtype=F64)
    qd = torch.randn(5, comp.n_joints, generator=g, dtype=F64)
    u = torch.randn(5, comp.n_joints, generator=g, dtype=F64)
    zero = torch.zeros_like(q)
    assert float(comp.joint_acceleration(q, zero, zero).abs().max()) < 1e-9
    assert float(plain.joint_acceleration(q, zero, zero).abs().max()) > 1.0  # it would fall
    G = plain.dynamics.gravity(q)
    torch.testing.assert_close(comp.joint_acceleration(q, qd, u), plain.joint_acceleration(q, qd, u + G))


def test_a_heavier_link_is_a_load_the_compensation_does_not_know():
    comp, plain = _arm("panda", True), _arm("panda", False)
    q = torch.tensor([comp.run_defaults["theta0"]], dtype=F64)
    heavy = comp.link_masses.clone()
    heavy[6] += 2.0
    zero = torch.zeros_like(q)
    acc = comp.joint_acceleration(q, zero, zero, masses=heavy[None])
    expected = plain.joint_acceleration(q, zero, plain.dynamics.gravity(q), masses=heavy[None])
    torch.testing.assert_close(acc, expected)
    assert float(acc.abs().max()) > 0.1


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_torch_and_pinocchio_plants_agree(name):
    pytest.importorskip("pinocchio")
    arm = _arm(name)
    q0 = torch.tensor([arm.run_defaults["theta0"]], dtype=F64).expand(2, -1)
    u = 0.05 * arm.u_max * torch.randn(6, 2, arm.n_joints, generator=torch.Generator().manual_seed(1), dtype=F64)
    out = {}
    for backend in ("torch", "pinocchio"):
        plant = Plant(arm, sample_time=0.1, batch_size=2, backend=backend)
        plant.reset(q0)
        plant.set_link_mass(arm.n_joints, float(arm.link_masses[-1]) + 1.0, instances=[1])
        out[backend] = torch.stack([plant.step(u[k]) for k in range(6)])
    torch.testing.assert_close(out["torch"], out["pinocchio"], rtol=0, atol=1e-10)


def test_the_option_is_validated_and_signed():
    with pytest.raises(RobotConfigError, match="gravity_compensation"):
        build_robot("panda", actuator={"type": "torque", "gravity_compensation": "yes"})
    on, off = robot_signature(_arm("panda", True), 0.1), robot_signature(_arm("panda", False), 0.1)
    assert on["actuator"]["gravity_compensation"] is True and "gravity_compensation" not in off["actuator"]
