"""The plant's two backends: pinocchio's ABA and the torch dynamics integrate the same arm alike."""

import pytest
import torch

from nnmpc.robot import Plant, RobotConfigError, build_robot
from nnmpc.robot.plant import AUTO_PINOCCHIO_MAX_BATCH

F64 = torch.float64


def run(robot, backend, inputs, theta0, masses=None, gains=None):
    plant = Plant(robot, batch_size=inputs.shape[1], backend=backend)
    assert plant.backend_name == backend
    plant.reset(theta0)
    for link, mass, instances in masses or []:
        plant.set_link_mass(link, mass, instances=instances)
    for joint, gain, instances in gains or []:
        plant.set_motor_gain(joint, gain, instances=instances)
    thetas, nodes = [], []
    for u in inputs:
        thetas.append(plant.step(u))
        nodes.append(plant.substep_theta.clone())
    return torch.stack(thetas), torch.stack(nodes), plant


@pytest.mark.parametrize("name", ["paper4dof", "panda", "ur5"])
def test_backends_agree_over_periods_with_a_mass_and_gain_change(name):
    robot = build_robot(name)
    gen = torch.Generator().manual_seed(0)
    n = robot.n_joints
    inputs = 0.5 * robot.u_max * (2 * torch.rand(4, 3, n, generator=gen, dtype=F64) - 1)
    lo, hi = robot.description.lower.clamp(min=-3.0), robot.description.upper.clamp(max=3.0)
    theta0 = torch.tensor(robot.run_defaults["theta0"], dtype=F64) + 0.05 * (hi - lo) * (
        torch.rand(3, n, generator=gen, dtype=F64) - 0.5)
    heavy = float(robot.link_masses[-1]) + 2.0
    changes = {"masses": [(n, heavy, [1])], "gains": [(1, 0.7, [2])]}
    a, nodes_a, pa = run(robot, "torch", inputs, theta0, **changes)
    b, nodes_b, pb = run(robot, "pinocchio", inputs, theta0, **changes)
    assert nodes_a.shape == nodes_b.shape == (4, 3, 11, n)
    assert (a - b).abs().max() < 1e-10
    assert (nodes_a - nodes_b).abs().max() < 1e-10
    assert (pa.theta_dot - pb.theta_dot).abs().max() < 1e-9
    # the changes acted, on their instance only
    base, _, _ = run(robot, "pinocchio", inputs, theta0)
    assert (b[:, 1] - base[:, 1]).abs().max() > 1e-4 and (b[:, 2] - base[:, 2]).abs().max() > 1e-4
    assert (b[:, 0] - base[:, 0]).abs().max() == 0


def test_pinocchio_backend_clips_and_counts_like_the_torch_one():
    robot = build_robot("panda")
    u = torch.tensor([[100.0, -90.0, 0.0, 0.0, 13.0, 0.0, -1.0]], dtype=F64)
    a, b = Plant(robot, backend="torch"), Plant(robot, backend="pinocchio")
    a.step(u)
    b.step(u)
    assert a.clip_count.tolist() == b.clip_count.tolist() == [[1, 1, 0, 0, 1, 0, 0]]
    assert (a.theta - b.theta).abs().max() < 1e-12


def test_auto_picks_pinocchio_for_small_float64_plants_and_torch_otherwise():
    robot = build_robot()
    assert Plant(robot).backend_name == "pinocchio"
    assert Plant(robot, batch_size=AUTO_PINOCCHIO_MAX_BATCH).backend_name == "pinocchio"
    assert Plant(robot, batch_size=AUTO_PINOCCHIO_MAX_BATCH + 1).backend_name == "torch"
    assert Plant(build_robot(), dtype=torch.float32).backend_name == "torch"


@pytest.mark.parametrize("kwargs", [{"backend": "bullet"}, {"backend": "pinocchio", "dtype": torch.float32},
                                    {"backend": "pinocchio", "compile": True}])
def test_bad_backend_choice_names_the_key(kwargs):
    with pytest.raises(RobotConfigError, match=r"plant\.backend"):
        Plant(build_robot(), **kwargs)


def test_plant_defaults_come_from_the_robot_config():
    panda = build_robot("panda")
    plant = Plant(panda)
    assert plant.sample_time == 0.1
    assert plant.theta[0].tolist() == panda.run_defaults["theta0"]
    assert Plant(build_robot()).sample_time == 0.5


def test_pinocchio_instances_integrated_together_equal_each_alone():
    """The backend integrates B instances' RK4 stages as (B, n) arrays on per-instance models:
    each instance (its own masses, payload, armature, viscous and Coulomb friction, some without
    Coulomb friction) equals the same instance integrated alone, and instance 0's model is left
    with its own parameters."""
    import numpy as np

    from nnmpc.robot.backends import PlantParameters
    from nnmpc.robot.backends.pinocchio_backend import PinocchioBackend

    robot = build_robot("panda")
    n, b = robot.n_joints, 4
    gen = torch.Generator().manual_seed(3)
    q = torch.tensor(robot.run_defaults["theta0"], dtype=F64) + 0.1 * torch.randn(b, n, generator=gen, dtype=F64)
    qd = 0.3 * torch.randn(b, n, generator=gen, dtype=F64)
    u = 0.3 * robot.u_max * (2 * torch.rand(b, n, generator=gen, dtype=F64) - 1)
    coulomb = 0.2 * torch.rand(b, n, generator=gen, dtype=F64)
    coulomb[1] = 0.0
    params = PlantParameters(
        masses=robot.link_masses.to(F64).expand(b, n) * (1 + 0.2 * torch.rand(b, n, generator=gen, dtype=F64)),
        gain=torch.ones(b, n, dtype=F64), viscous_scale=0.5 + 1.5 * torch.rand(b, n, generator=gen, dtype=F64),
        coulomb=coulomb, armature_scale=0.7 + 0.6 * torch.rand(b, n, generator=gen, dtype=F64),
        payload=2.0 * torch.rand(b, generator=gen, dtype=F64))
    together = PinocchioBackend(robot).advance(q, qd, u, params, 0.01, 10)
    for i in range(b):
        one = PlantParameters(*(None if v is None else v[i: i + 1] for v in
                                (params.masses, params.gain, params.viscous_scale, params.coulomb,
                                 params.armature_scale, params.payload)))
        alone = PinocchioBackend(robot).advance(q[i: i + 1], qd[i: i + 1], u[i: i + 1], one, 0.01, 10)
        for x, y in zip(together, alone, strict=True):
            np.testing.assert_allclose(x[i: i + 1].numpy(), y.numpy(), rtol=1e-13, atol=1e-13)
    assert not torch.equal(together[0][0], together[0][1])
