"""The plant: eq. [12] with Table II, RK4 under zero-order hold, clipping, per-instance changes."""

import logging

import pytest
import torch

from nnmpc.robot import Plant, RobotConfigError, build_robot, check_actuators, packaged_urdf

F64 = torch.float64


def test_steady_speed_and_stall_torque_match_spec():
    """docs/model.md#orders-of-magnitude: ~0.305 rad/s (joints 1-2), 2.56 rad/s (3-4) at 24 V; stall 184 / 18.4 N m."""
    robot = build_robot()
    assert torch.allclose(robot.no_load_speed(), torch.tensor([0.305, 0.305, 2.556, 2.556], dtype=F64), atol=2e-3)
    assert torch.allclose(robot.max_joint_torque(), torch.tensor([184.33, 184.33, 18.433, 18.433], dtype=F64),
                          atol=0.01)
    # joint 1 under gravity-free motion: the simulated speed approaches the steady value
    plant = Plant(robot, theta0=torch.tensor([0.0, 0.0, 0.0, 0.0]), joint_stops=False)  # 6 rad: past its stop
    for _ in range(40):  # 20 s = 6 time constants
        plant.step(torch.tensor([24.0, 0.0, 0.0, 0.0]))
    assert abs(plant.theta_dot[0, 0].item() - 0.305) < 2e-3


def test_energy_never_increases_without_input_or_friction():
    robot = build_robot(friction={"D_v": 0.0, "D_d": 0.0}, actuator={"B_m": 0.0})
    plant = Plant(robot, batch_size=4, substeps=10)
    plant.reset(torch.randn(4, 4, dtype=F64), theta_dot0=torch.randn(4, 4, dtype=F64))
    energy = [plant.energy()]
    for _ in range(40):
        plant.step(torch.zeros(4, 4))
        energy.append(plant.energy())
    e = torch.stack(energy)
    assert (e[1:] - e[:-1] <= 1e-9 * e.abs().max()).all()
    assert (e[-1] < e[0]).all()  # back-EMF damping dissipates


def test_energy_conserved_without_any_damping():
    """With motor damping and friction removed too, RK4 conserves the total energy closely."""
    robot = build_robot(friction={"D_v": 0.0, "D_d": 0.0}, actuator={"B_m": 0.0, "K_E": 0.0})
    plant = Plant(robot, substeps=50)
    plant.reset(torch.tensor([0.3, 0.2, -0.5, 0.4]), theta_dot0=torch.tensor([0.2, -0.1, 0.5, 0.3]))
    e0 = plant.energy()
    for _ in range(10):
        plant.step(torch.zeros(1, 4))
    assert torch.allclose(plant.energy(), e0, rtol=1e-8)


@pytest.mark.parametrize(("friction", "tol"), [({"D_d": 0.0}, 1e-4), ({}, 1e-3)])
def test_substeps_10_vs_200(friction, tol):
    """20 s of random voltages. With smooth friction 10 RK4 substeps agree with 200 to 1e-4 rad.
    The spec's Coulomb term tanh(θ̇/0.01) switches within ~20 ms whenever a joint reverses, which
    a 50 ms step under-resolves: there the agreement is 2.5e-4 to 5.5e-4 rad (measured, 5 robots)."""
    torch.manual_seed(1)
    robot = build_robot(friction=friction)
    volts = (torch.rand(40, 2, 4, dtype=F64) * 2 - 1) * 24  # 20 s at T = 0.5 s, two robots
    # the free dynamics (a stop struck within a substep is resolved to one substep only)
    coarse = Plant(robot, substeps=10, batch_size=2, joint_stops=False)
    fine = Plant(robot, substeps=200, batch_size=2, joint_stops=False)
    for v in volts:
        a, b = coarse.step(v), fine.step(v)
    assert (a - b).abs().max() < tol


def test_clipping_counted_and_nonfinite_applied_as_zero():
    plant = Plant(build_robot(), batch_size=2)
    v = torch.tensor([[30.0, -24.0, 0.0, -100.0], [1.0, 2.0, 3.0, 4.0]])
    plant.step(v)
    assert plant.clip_count.tolist() == [[1, 0, 0, 1], [0, 0, 0, 0]]
    ref = Plant(build_robot(), batch_size=2)
    ref.step(v.clamp(-24, 24))
    assert torch.equal(plant.theta, ref.theta)
    nan_plant, zero_plant = Plant(build_robot()), Plant(build_robot())
    nan_plant.step(torch.tensor([[float("nan"), 1.0, 1.0, 1.0]]))
    zero_plant.step(torch.tensor([[0.0, 1.0, 1.0, 1.0]]))
    assert torch.equal(nan_plant.theta, zero_plant.theta)


def test_batched_plant_equals_per_robot_loop_and_masses_stay_local():
    torch.manual_seed(2)
    robot = build_robot()
    theta0 = torch.randn(3, 4, dtype=F64) * 0.5
    volts = (torch.rand(6, 3, 4, dtype=F64) * 2 - 1) * 24
    batched = Plant(robot, batch_size=3)
    batched.reset(theta0)
    batched.set_link_mass(4, 2.3, instances=[1])
    singles = [Plant(robot) for _ in range(3)]
    for i, p in enumerate(singles):
        p.reset(theta0[i])
    singles[1].set_link_mass("link4", 2.3)
    for v in volts:
        out = batched.step(v)
        for i, p in enumerate(singles):
            assert torch.allclose(out[i], p.step(v[i : i + 1])[0], atol=1e-12)
    assert batched.link_masses[:, 3].tolist() == [0.3, 2.3, 0.3]


def test_heavier_link_changes_the_motion():
    base, heavy = Plant(build_robot()), Plant(build_robot())
    heavy.set_link_mass(4, 2.3)
    for _ in range(4):
        base.step(torch.zeros(1, 4))
        heavy.step(torch.zeros(1, 4))
    assert heavy.theta[0, 3] < base.theta[0, 3] - 1e-3  # sags more under gravity


def test_step_returns_a_copy_not_the_state():
    plant = Plant(build_robot())
    theta = plant.step(torch.zeros(1, 4))
    theta += 1.0
    assert not torch.equal(theta, plant.theta)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"link_masses": [1.0, -0.5, 0.4, 0.3]}, "robot.link_masses"),
        ({"actuator": {"gear_ratios": [0.01, 0.0, 0.1, 0.1]}}, "robot.actuator.gear_ratios"),
        ({"urdf": "/nonexistent/arm.urdf"}, "robot.urdf"),
        ({"actuator": {"gear_ratios": {"joint1": 0.01, "joint2": 0.01, "joint3": 0.1, "elbow": 0.1}}},
         "robot.actuator.gear_ratios"),
        ({"link_masses": {"link9": 1.0}}, "robot.link_masses"),
        ({"actuator": {"v_max": 0.0}}, "robot.actuator.v_max"),
        ({"actuator": {"R_a": -1.0}}, "robot.actuator.R_a"),
        ({"actuator": {"K_X": 1.0}}, "robot.actuator"),
        ({"actuator": {"type": "hydraulic"}}, "robot.actuator.type"),
        ({"urdf": str(packaged_urdf("paper4dof")), "actuator": {"type": "dc_motor", "v_max": 24.0}},
         "robot.actuator: dc_motor needs"),
        ({"actuator": {"type": "torque", "u_max": -1.0}}, "robot.actuator.u_max"),
        ({"friction": {"smoothing": 0.0}}, "robot.friction.smoothing"),
        ({"friction": {"D_x": 0.0}}, "robot.friction"),
        ({"actuator": {"gear_ratios": [0.01, 0.01]}}, "robot.actuator.gear_ratios"),
        ({"link_radius": -0.1}, "robot.link_radius"),
        ({"sample_time": 0.0}, "robot.sample_time"),
        ({"horizon": 0}, "robot.horizon"),
        ({"control_horizon": 6}, "robot.control_horizon"),
        ({"theta0": [0.0, 0.6]}, "robot.theta0"),
        ({"theta0": [0.0, 3.0, 0.0, 0.0]}, "robot.theta0"),
        ({"limits": {"lower": {"joint2": 3.0}}}, "robot.limits"),
        ({"limits": {"stiffness": 1.0}}, "robot.limits"),
        ({"capsules": "spheres"}, "robot.capsules"),
        ({"gear_ratios": [0.01, 0.01, 0.1, 0.1]}, "robot"),
    ],
)
def test_bad_robot_config_names_the_key(kwargs, key):
    with pytest.raises(RobotConfigError, match=key.replace(".", r"\.")):
        build_robot(**kwargs)


def test_unknown_joint_name_is_named():
    with pytest.raises(RobotConfigError, match="elbow"):
        build_robot(actuator={"gear_ratios": {"joint1": 0.01, "joint2": 0.01, "joint3": 0.1, "elbow": 0.1}})


@pytest.mark.parametrize(("kwargs", "key"), [({"sample_time": 0.0}, "plant.sample_time"),
                                             ({"substeps": 0}, "plant.substeps")])
def test_bad_plant_config_names_the_key(kwargs, key):
    with pytest.raises(RobotConfigError, match=key.replace(".", r"\.")):
        Plant(build_robot(), **kwargs)


def test_actuator_check_flags_20kg_but_not_2kg(caplog):
    robot = build_robot()
    heavy = robot.link_masses.clone()
    heavy[3] += 20.0
    with caplog.at_level(logging.WARNING):
        report = check_actuators(robot, heavy)
    assert "joint3" in report.insufficient
    msg = next(m for m in report.messages() if "joint3" in m)
    assert "110." in msg and "18.4" in msg  # docs/model.md#s4: about 110 N m against 18.4 N m
    assert any("joint3" in r.message for r in caplog.records)
    light = robot.link_masses.clone()
    light[3] += 2.0
    assert check_actuators(robot, light).ok
    # the worst gravity torque of joint 4 at nominal mass: the stretched link, m g l / 2
    assert abs(check_actuators(robot).max_gravity_torque[3] - 0.3 * 9.81 * 0.15) < 1e-9
