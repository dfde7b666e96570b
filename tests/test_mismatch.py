"""Plant mismatch (issue 20, item 2): the plant is not its description, the model is.

A payload at the end effector, viscous and Coulomb friction, armature and a payload picked up
mid-run change the plant instance they are drawn for, never the robot description the models
were pretrained on; the oracle model, which reads the true plant, sees them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from nnmpc.errors import UserError
from nnmpc.robot import Plant, RobotConfigError, build_robot
from nnmpc.robot.backends import pinocchio_available
from nnmpc.robot.plant import Payload, PlantMismatch
from nnmpc.runner import CONF_DIR

F64 = torch.float64
needs_pin = pytest.mark.skipif(not pinocchio_available(), reason="pinocchio not installed")


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=["logger.enabled=false", *overrides])


# ----------------------------------------------------------------------------- the payload
def test_payload_gravity_torque_is_mass_times_g_times_lever_arm():
    """At rest, a point mass m at the end effector p adds m g times the horizontal lever arm of p
    about each horizontal joint axis: for the Panda's joint 2 (axis horizontal at θ0) the lever
    is the horizontal distance of p from the axis line."""
    robot = build_robot("panda")
    q = torch.tensor([robot.run_defaults["theta0"]], dtype=F64)
    m = 1.7
    _, _, g_p = robot.payload_terms(q, torch.zeros_like(q), torch.tensor([m], dtype=F64))
    f = robot.kinematics.frames(q)
    a, o, p = f.axes[0, 1], f.origins[0, 1], f.ee[0]
    assert abs(float(a[2])) < 1e-12  # joint 2's axis is horizontal here
    r = p - o
    r_h = r - torch.dot(r, a) * a  # the part of p - o across the axis
    lever = math.hypot(float(r_h[0]), float(r_h[1]))  # its horizontal length
    assert abs(abs(float(g_p[0, 1])) - m * robot.gravity * lever) < 1e-12
    # and the vertical first axis carries none of it
    assert abs(float(g_p[0, 0])) < 1e-12


def _pinocchio_with_body(robot, m: float):
    """An independent reference: pinocchio's model of the arm (link masses as described) with a
    point body of m kg appended to the last joint at the end-effector point."""
    import pinocchio as pin

    from nnmpc.robot.backends.pinocchio_backend import build_pinocchio_model

    model = build_pinocchio_model(robot)
    tool = robot.description.tool.numpy()
    model.appendBodyToJoint(model.njoints - 1, pin.Inertia(m, tool[:3, 3].copy(), np.zeros((3, 3))),
                            pin.SE3.Identity())
    return pin, model, model.createData()


@needs_pin
@pytest.mark.parametrize("name", ["paper4dof", "panda", "ur5"])
def test_payload_terms_match_pinocchio(name):
    """M, C and G with the payload equal pinocchio's with an appended body, at random states."""
    robot = build_robot(name)
    m = 1.3
    pin, model, data = _pinocchio_with_body(robot, m)
    plain = build_robot(name)
    from nnmpc.robot.backends.pinocchio_backend import build_pinocchio_model

    base = build_pinocchio_model(plain)
    base_data = base.createData()
    g = torch.Generator().manual_seed(3)
    q = torch.rand(3, robot.n_joints, generator=g, dtype=F64) * 2 - 1
    qd = torch.rand(3, robot.n_joints, generator=g, dtype=F64) * 2 - 1
    mp, cp, gp = robot.payload_terms(q, qd, torch.full((3,), m, dtype=F64))
    for b in range(3):
        qb, vb = q[b].numpy(), qd[b].numpy()
        dM = pin.crba(model, data, qb) - pin.crba(base, base_data, qb)
        dG = pin.computeGeneralizedGravity(model, data, qb) - pin.computeGeneralizedGravity(base, base_data, qb)
        dC = (pin.rnea(model, data, qb, vb, np.zeros_like(vb)) - pin.rnea(base, base_data, qb, vb, np.zeros_like(vb))
              - dG)
        dM = np.triu(dM) + np.triu(dM, 1).T  # crba fills the upper triangle
        np.testing.assert_allclose(mp[b].numpy(), dM, atol=1e-10)
        np.testing.assert_allclose(gp[b].numpy(), dG, atol=1e-10)
        np.testing.assert_allclose(cp[b].numpy(), dC, atol=1e-10)


# ----------------------------------------------------------------------------- the plant
def _mismatch(n: int) -> PlantMismatch:
    return PlantMismatch(payload=1.5, viscous_scale=tuple(0.5 + 0.2 * i for i in range(n)), coulomb=0.4,
                         armature_scale=1.3)


@needs_pin
@pytest.mark.parametrize("name", ["paper4dof", "panda"])
def test_mismatched_plant_torch_and_pinocchio_agree_and_differ_from_nominal(name):
    robot = build_robot(name)
    n = robot.n_joints
    u = 0.2 * robot.u_max * torch.linspace(-1, 1, n, dtype=F64)
    theta = {}
    for backend in ("torch", "pinocchio"):
        plant = Plant(robot, batch_size=2, backend=backend)
        plant.set_mismatch(_mismatch(n), instances=[1])
        for _ in range(4):
            plant.step(u.expand(2, n))
        theta[backend] = plant.theta
    torch.testing.assert_close(theta["torch"], theta["pinocchio"], atol=1e-10, rtol=0)
    assert float((theta["torch"][0] - theta["torch"][1]).abs().max()) > 1e-3  # instance 1 is another arm


def test_energy_with_payload_and_armature_is_conserved_without_damping():
    """The payload's kinetic and potential energy and the scaled rotor energy are part of the
    plant's energy: with no damping and no input it is conserved by RK4."""
    robot = build_robot(friction={"D_v": 0.0, "D_d": 0.0}, actuator={"B_m": 0.0, "K_E": 0.0})
    plant = Plant(robot, substeps=50, backend="torch")
    plant.set_mismatch(PlantMismatch(payload=2.0, armature_scale=0.7))
    plant.reset(torch.tensor([0.3, 0.2, -0.5, 0.4]), theta_dot0=torch.tensor([0.2, -0.1, 0.5, 0.3]))
    plant.set_mismatch(PlantMismatch(payload=2.0, armature_scale=0.7))  # reset restores the description
    e0 = plant.energy()
    for _ in range(10):
        plant.step(torch.zeros(1, 4))
    torch.testing.assert_close(plant.energy(), e0, rtol=1e-8, atol=0)


def test_friction_and_armature_scales_change_the_plant_not_the_robot():
    robot = build_robot("panda")
    viscous, armature = robot.friction.viscous.clone(), robot.actuator.armature.clone()
    nominal = Plant(robot, backend="torch")
    plant = Plant(robot, backend="torch")
    plant.set_mismatch(PlantMismatch(viscous_scale=2.0, coulomb=0.5, armature_scale=0.7))
    u = torch.full((1, 7), 3.0, dtype=F64)
    for _ in range(3):
        nominal.step(u)
        plant.step(u)
    assert float((plant.theta - nominal.theta).abs().max()) > 1e-4
    assert torch.equal(robot.friction.viscous, viscous) and torch.equal(robot.actuator.armature, armature)
    assert plant.parameters().viscous_scale is not None and nominal.parameters().viscous_scale is None
    # each knob on its own moves the plant
    for knob in (PlantMismatch(viscous_scale=2.0), PlantMismatch(coulomb=0.5), PlantMismatch(armature_scale=0.7),
                 PlantMismatch(payload=1.0)):
        other = Plant(robot, backend="torch")
        other.set_mismatch(knob)
        for _ in range(3):
            other.step(u)
        assert float((other.theta - nominal.theta).abs().max()) > 1e-5, knob


def _world(*overrides: str):
    from nnmpc.sim.campaign import draw_scenarios
    from nnmpc.sim.world import World

    cfg = _cfg(*overrides)
    robot = instantiate(cfg.robot)
    scenarios = [d.scenario for d in draw_scenarios(cfg)]
    return cfg, robot, World(robot, scenarios, float(cfg.sample_time), 10, backend="torch")


def test_the_world_gives_each_robot_its_drawn_mismatch_and_the_model_none():
    cfg, robot, world = _world("experiment=panda_path", "campaign.robots=3",
                               "+scenario.mismatch={payload:{uniform:[0,2]},viscous_scale:{uniform:[0.5,2]},"
                               "armature_scale:{uniform:[0.7,1.3]},coulomb:0.2}")
    payload = world.plant.payload
    assert payload.shape == (3,) and bool(((payload >= 0) & (payload <= 2)).all())
    assert len(set(payload.tolist())) == 3  # drawn per robot
    assert bool(((world.plant.viscous_scale >= 0.5) & (world.plant.viscous_scale <= 2)).all())
    assert bool((world.plant.coulomb == 0.2).all())
    # the robot description (what the controller's models are built from) is untouched
    from nnmpc.sim.build import build_controller

    ctrl = build_controller(cfg, robot, world.scenarios, world.plant)
    assert not hasattr(ctrl.model, "plant") or ctrl.model.plant is None  # the learned model reads no plant
    assert torch.equal(robot.friction.coulomb, torch.zeros(7, dtype=F64))


def test_the_oracle_reads_the_true_mismatched_plant():
    from nnmpc.predictors.oracle import OraclePredictor

    robot = build_robot("panda")
    plant = Plant(robot, backend="torch")
    plant.set_mismatch(_mismatch(7))
    oracle = OraclePredictor(robot, sample_time=0.1, substeps=10, plant=plant)
    u = torch.full((1, 7), 2.0, dtype=F64)
    plant.step(u)
    predicted = oracle.step(plant.theta, plant.theta, u)
    blind = OraclePredictor(robot, sample_time=0.1, substeps=10)
    blind.observe(plant.theta_dot, plant.link_masses, plant.motor_gain)
    nominal = blind.step(plant.theta, plant.theta, u)
    truth = plant.step(u)
    torch.testing.assert_close(predicted, truth, atol=1e-12, rtol=0)
    assert float((nominal - truth).abs().max()) > 1e-5


def test_a_payload_picked_up_mid_run_arrives_at_its_sample():
    _, _, world = _world("experiment=panda_path", "+scenario.mismatch={payload:0.5,pickup:{time:0.3,mass:1.25}}")
    u = torch.zeros(1, 7, dtype=F64)
    payloads, events = [], []
    for _ in range(6):
        events += world.apply_events()
        payloads.append(float(world.plant.payload[0]))
        world.step(u)
    assert payloads == [0.5, 0.5, 0.5, 1.75, 1.75, 1.75]  # from t = 0.3 s, the fourth sample at T = 0.1 s
    assert [e for _, e in events if "payload" in e] == ["payload of 1.250 kg picked up (end-effector load now "
                                                        "1.750 kg)"]


# ----------------------------------------------------------------------------- bad values
@pytest.mark.parametrize(("override", "message"), [
    ("+scenario.mismatch.payload=-1", "scenario.mismatch.payload=-1 is invalid: allowed a finite number >= 0 kg"),
    ("+scenario.mismatch.viscous_scale=nan", "scenario.mismatch.viscous_scale=nan is invalid"),
    ("+scenario.mismatch.armature_scale=[1,1]", "scenario.mismatch.armature_scale=\\[1, 1\\] is invalid: allowed "
                                                "one number or 4"),
    ("+scenario.mismatch.coulomb=-0.1", "scenario.mismatch.coulomb=-0.1 is invalid"),
    ("+scenario.mismatch.pickup={time:-1,mass:1}", "scenario.mismatch.pickup.time=-1 is invalid"),
    ("+scenario.mismatch.pickup={time:500,mass:1}", "scenario.mismatch.pickup.time=500.0 is invalid: allowed "
                                                    "\\[0, duration"),
    ("+scenario.mismatch.load=1", "scenario.mismatch: unknown key\\(s\\) \\['load'\\]"),
])
def test_bad_mismatch_values_are_refused_naming_the_key(override, message):
    from nnmpc.sim.campaign import draw_scenarios

    cfg = _cfg("scenario=rectangle_static", override)
    with pytest.raises(UserError, match=message):
        draw_scenarios(cfg)  # as the runner builds them


def test_mismatch_defaults_and_checks_of_the_class():
    assert PlantMismatch.from_config(None).is_nominal and PlantMismatch.from_config({}).is_nominal
    m = PlantMismatch.from_config({"payload": 1, "pickup": {"time": 2, "mass": 0.5}}, n_joints=7)
    assert m.payload == 1.0 and m.pickup == Payload(2.0, 0.5) and not m.is_nominal
    with pytest.raises(RobotConfigError, match="scenario.mismatch.payload=True is invalid"):
        PlantMismatch.from_config({"payload": True})
    with pytest.raises(ValueError, match="payload: must be a finite mass >= 0 kg"):
        Plant(build_robot(), backend="torch").set_payload(-2.0)
