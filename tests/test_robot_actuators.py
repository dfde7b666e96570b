"""Actuators (dc_motor, torque), robot configs and their run defaults, for any number of joints."""

import logging

import pytest
import torch
from conftest import planar_chain_urdf
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from nnmpc.robot import ActuatedArm, DCMotor, RobotConfigError, TorqueSource, build_robot, check_actuators
from nnmpc.runner import CONF_DIR

F64 = torch.float64


def test_dc_motor_joint_acceleration_is_eq12():
    """(J_m + R² M) θ̈ + (B_m + K_E K_T / R_a) θ̇ + R² (C + G + D) = R (K_T / R_a) g V, written out."""
    robot = build_robot()
    gen = torch.Generator().manual_seed(0)
    q, qd = torch.randn(5, 4, generator=gen, dtype=F64), torch.randn(5, 4, generator=gen, dtype=F64)
    v = 24 * (2 * torch.rand(5, 4, generator=gen, dtype=F64) - 1)
    gain = 0.5 + torch.rand(5, 4, generator=gen, dtype=F64)
    t = robot.dynamics.terms(q, qd)
    R = torch.tensor([0.01, 0.01, 0.1, 0.1], dtype=F64)
    R_a, K_E, K_T, B_m, J_m = 6.51, 0.7, 0.5, 6.4e-3, 0.2
    D = 1.0 * qd + 0.5 * torch.tanh(qd / 0.01)
    lhs = J_m * torch.eye(4, dtype=F64) + R[:, None] ** 2 * t.mass_matrix
    rhs = R * K_T / R_a * gain * v - (B_m + K_E * K_T / R_a) * qd - R**2 * (t.coriolis + t.gravity + D)
    expected = torch.linalg.solve(lhs, rhs)
    assert torch.allclose(robot.joint_acceleration(q, qd, v, motor_gain=gain), expected, rtol=1e-12, atol=1e-12)


def test_torque_arm_joint_acceleration():
    robot = build_robot("panda")
    gen = torch.Generator().manual_seed(1)
    q = torch.tensor(robot.run_defaults["theta0"], dtype=F64) + 0.2 * torch.randn(4, 7, generator=gen, dtype=F64)
    qd = torch.randn(4, 7, generator=gen, dtype=F64)
    tau = robot.u_max * (2 * torch.rand(4, 7, generator=gen, dtype=F64) - 1)
    gain = torch.ones(4, 7, dtype=F64)
    gain[2, 3] = 0.5
    t = robot.dynamics.terms(q, qd)
    M = t.mass_matrix + 0.1 * torch.eye(7, dtype=F64)
    assert robot.actuator.gravity_compensation  # the Panda's torques come on top of its own G(q)
    expected = torch.linalg.solve(M, gain * tau - 1.0 * qd - t.coriolis)
    assert torch.allclose(robot.joint_acceleration(q, qd, tau, motor_gain=gain), expected, rtol=1e-12, atol=1e-12)


def test_input_description_and_bounds():
    paper, panda, ur5 = build_robot(), build_robot("panda"), build_robot("ur5")
    assert (paper.input_name, paper.input_unit, paper.input_symbol) == ("voltage", "V", "V")
    assert (panda.input_name, panda.input_unit, panda.input_symbol) == ("torque", "N m", "τ")
    assert isinstance(paper.actuator, DCMotor) and isinstance(ur5.actuator, TorqueSource)
    assert paper.u_max.tolist() == [24.0] * 4 and paper.u_max.dtype == F64
    assert panda.u_max.tolist() == [87.0] * 4 + [12.0] * 3  # the URDF's efforts
    assert ur5.u_max.tolist() == [150.0] * 3 + [28.0] * 3
    assert torch.equal(panda.max_joint_torque(), panda.u_max)
    assert paper.v_max == 24.0
    with pytest.raises(RobotConfigError, match="robot.u_max"):
        _ = panda.v_max


def test_per_joint_values_as_scalar_list_or_mapping():
    names = build_robot("ur5").description.joint_names
    as_list = build_robot("ur5", actuator={"u_max": [100.0, 100.0, 100.0, 20.0, 20.0, 20.0]})
    as_map = build_robot("ur5", actuator={"u_max": {n: (100.0 if i < 3 else 20.0) for i, n in enumerate(names)}})
    partial = build_robot("ur5", actuator={"u_max": {"wrist_3_joint": 5.0}})
    assert torch.equal(as_list.u_max, as_map.u_max)
    assert partial.u_max.tolist() == [150.0] * 3 + [28.0, 28.0, 5.0]
    assert build_robot("ur5", actuator={"armature": 0.5}).actuator.armature.tolist() == [0.5] * 6


@pytest.mark.parametrize(("kwargs", "key"), [
    ({"actuator": {"u_max": {"elbow": 3.0}}}, r"robot\.actuator\.u_max: unknown name.*elbow"),
    ({"actuator": {"u_max": [1.0, 2.0]}}, r"robot\.actuator\.u_max: expected 6 values"),
    ({"actuator": {"armature": -0.1}}, r"robot\.actuator\.armature"),
    ({"actuator": {"type": "nnmpc.robot.friction.JointFriction"}}, r"robot\.actuator\.type"),
    ({"limits": {"effort": {"elbow_joint": -1.0}}}, r"robot\.limits\.effort"),
    ({"theta0": [0.0] * 5}, r"robot\.theta0"),
    ({"ee_link": "nowhere"}, r"robot\.ee_link"),
])
def test_bad_values_name_the_key(kwargs, key):
    with pytest.raises(RobotConfigError, match=key):
        build_robot("ur5", **kwargs)


def test_actuator_by_dotted_class_path():
    robot = build_robot("ur5", actuator={"type": "nnmpc.robot.actuators.torque.TorqueSource", "u_max": 10.0})
    assert isinstance(robot.actuator, TorqueSource) and robot.u_max.tolist() == [10.0] * 6


def test_limits_and_masses_overrides():
    robot = build_robot("panda", limits={"lower": {"panda_joint1": -1.0}, "effort": {"panda_joint7": 6.0}},
                        link_masses={"panda_link7": 3.0, **{f"panda_link{i}": 1.0 for i in range(1, 7)}})
    d = robot.description
    assert d.lower[0].item() == -1.0 and d.upper[0].item() == 2.8973 and d.lower[3].item() == -3.0718
    assert robot.u_max[6].item() == 6.0  # the torque bound follows the effort limit
    assert robot.link_masses.tolist() == [1.0] * 6 + [3.0]


@pytest.mark.parametrize(("name", "n", "run"), [
    ("paper4dof", 4, {"sample_time": 0.5, "horizon": 5, "control_horizon": 2, "theta0": [0.0, 0.6, -1.2, 0.6]}),
    ("panda", 7, {"sample_time": 0.1, "horizon": 10, "control_horizon": 3}),
    ("ur5", 6, {"sample_time": 0.1, "horizon": 10, "control_horizon": 3}),
])
def test_robot_configs_compose_and_give_run_defaults(name, n, run):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[f"robot={name}"])
    robot = instantiate(cfg.robot)
    assert isinstance(robot, ActuatedArm) and robot.n_joints == n
    for k, v in run.items():
        assert robot.run_defaults[k] == v
    theta0 = torch.tensor(robot.run_defaults["theta0"], dtype=F64)
    d = robot.description
    assert theta0.shape == (n,) and ((theta0 >= d.lower) & (theta0 <= d.upper)).all()
    # the Hydra-built robot is the one build_robot(name) gives
    same = build_robot(name)
    assert torch.equal(same.u_max, robot.u_max) and torch.equal(same.kinematics.capsule_points,
                                                                robot.kinematics.capsule_points)


def test_start_postures_are_away_from_singularities():
    for name in ("panda", "ur5"):
        robot = build_robot(name)
        q = torch.tensor(robot.run_defaults["theta0"], dtype=F64)
        J = torch.autograd.functional.jacobian(lambda x, kin=robot.kinematics: kin.ee_position(x[None])[0], q)
        assert torch.linalg.svdvals(J).min() > 0.2  # m/rad, position Jacobian


def test_a_urdf_without_a_config_gets_a_torque_source_from_its_efforts(tmp_path):
    path = tmp_path / "three.urdf"
    path.write_text(planar_chain_urdf([0.4, 0.3, 0.2], [1.0, 0.8, 0.5]))
    robot = build_robot(str(path))
    assert robot.n_joints == 3 and robot.input_name == "torque"
    assert robot.u_max.tolist() == [10.0] * 3  # effort="10" in the file
    assert robot.run_defaults == {"sample_time": 0.1, "horizon": 10, "control_horizon": 3, "theta0": [0.0] * 3}
    assert robot.no_load_speed().isinf().all()  # nothing damps it
    assert robot.joint_acceleration(torch.zeros(2, 3), torch.zeros(2, 3), torch.zeros(2, 3)).shape == (2, 3)


def test_actuator_check_for_torque_arms(caplog):
    for name in ("panda", "ur5"):
        assert check_actuators(build_robot(name), samples=512).ok
    panda = build_robot("panda")
    heavy = panda.link_masses.clone()
    heavy[6] += 10.0  # a 10 kg payload at the flange
    with caplog.at_level(logging.WARNING):
        report = check_actuators(panda, heavy, samples=512)
    assert not report.ok and "panda_joint2" in report.insufficient
    assert report.max_joint_torque == tuple(panda.u_max.tolist())
    assert any("exceeds the actuator's maximum torque 87.0 N m" in r.message for r in caplog.records)


def test_total_energy_includes_the_reflected_rotor_inertia():
    robot = build_robot("ur5")
    q = torch.tensor([robot.run_defaults["theta0"]], dtype=F64)
    qd = torch.full((1, 6), 0.3, dtype=F64)
    rigid = robot.dynamics.kinetic_energy(q, qd) + robot.dynamics.potential_energy(q)
    assert torch.allclose(robot.total_energy(q, qd) - rigid, torch.tensor([0.5 * 0.1 * 6 * 0.09], dtype=F64))
