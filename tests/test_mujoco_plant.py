"""The MuJoCo plant (plant.backend=mujoco) against the built-in plant, and its contacts and errors.

Cross-check bounds (measured on this machine, the bound set about 10x above unless the numerics
give a floor): with contacts and joint limits off, MuJoCo's RK4 at the built-in plant's own step
(T / substeps) follows the built-in RK4 (pinocchio's ABA) to 2.5e-15 rad (Panda), 4.3e-15 (UR5),
1.4e-12 (paper4dof, D_d = 0) over 1 s of random inputs: both integrate the same equations with the
same scheme, so only rounding separates them; bound 1e-9 rad. MuJoCo's mass matrix equals nnmpc's
to 2e-15 (Panda, UR5); the paper's arm gets 1e-10 kg m² on its singular rod inertias
(mujoco_backend.INERTIA_FLOOR), 3e-10 in M; bound 1e-9.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")

from nnmpc.robot import Plant, build_robot  # noqa: E402
from nnmpc.robot.backends import PlantParameters  # noqa: E402
from nnmpc.robot.errors import RobotConfigError  # noqa: E402
from nnmpc.robot.plant import PlantMismatch  # noqa: E402

NO_CONSTRAINTS = {"contacts": False, "limits": False}
ARMS = {"panda": {}, "ur5": {}, "paper4dof": {"friction": {"D_d": 0.0}}}


def _robot(name: str):
    return build_robot(name, **ARMS[name])


def _inputs(robot, seconds: float, seed: int = 0) -> torch.Tensor:
    """A random piecewise-constant input profile (K, n) within ±0.3 u_max, one value per sample."""
    K = int(round(seconds / float(robot.run_defaults["sample_time"])))
    rng = np.random.default_rng(seed)
    return torch.tensor(rng.uniform(-0.3, 0.3, (K, robot.n_joints))) * robot.u_max


@pytest.mark.parametrize("name", list(ARMS))
def test_rk4_at_the_same_step_matches_the_built_in_plant(name):
    robot = _robot(name)
    ref = Plant(robot, backend="torch", joint_stops=False)
    mj = Plant(robot, backend="mujoco", backend_options={**NO_CONSTRAINTS, "integrator": "rk4", "timestep": 1.0})
    worst, moved = 0.0, 0.0
    for u in _inputs(robot, 1.0):
        a, b = ref.step(u), mj.step(u)
        worst = max(worst, float((a - b).abs().max()))
        moved = max(moved, float((a - ref._theta0).abs().max()))
        assert torch.allclose(ref.substep_theta, mj.substep_theta, atol=1e-9, rtol=0)
    assert mj.backend.last_step_count == ref.substeps  # one MuJoCo step per RK4 substep
    assert moved > 0.05  # the profile moves the arm
    assert worst <= 1e-9


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_default_integrator_converges_to_the_built_in_plant(name):
    """MuJoCo's implicitfast (first order) at 2 ms and 0.5 ms: the gap to the RK4 plant shrinks
    about 4x with the step (Panda 2.8e-2 -> 7.1e-3 rad, UR5 8.8e-3 -> 2.2e-3 over 1 s)."""
    robot = _robot(name)
    U = _inputs(robot, 1.0)
    gaps = []
    for step in (0.002, 0.0005):
        ref = Plant(robot, backend="torch", joint_stops=False)
        mj = Plant(robot, backend="mujoco", backend_options={**NO_CONSTRAINTS, "timestep": step})
        gaps.append(max(float((ref.step(u) - mj.step(u)).abs().max()) for u in U))
    assert gaps[0] < 0.1
    assert 2.5 < gaps[0] / gaps[1] < 6.0


@pytest.mark.parametrize("name", list(ARMS))
def test_mass_matrix_equals_nnmpc(name):
    robot = _robot(name)
    plant = Plant(robot, backend="mujoco")
    model = plant.backend.model()
    data = mujoco.MjData(model)
    n = robot.n_joints
    q = torch.tensor(np.random.default_rng(1).uniform(-math.pi, math.pi, (6, n)))
    nnmpc_m = robot.dynamics.mass_matrix(q).numpy()
    for i in range(q.shape[0]):
        data.qpos[:] = q[i].numpy()
        mujoco.mj_forward(model, data)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, data, M)
        np.testing.assert_allclose(M - np.diag(model.dof_armature), nnmpc_m[i], rtol=0, atol=1e-9)
    np.testing.assert_allclose(model.dof_armature, robot.actuator.armature.numpy(), rtol=0, atol=0)


def test_gravity_compensation_holds_the_arm_and_a_payload_sags_it():
    robot = _robot("panda")
    still = Plant(robot, backend="mujoco")
    loaded = Plant(robot, backend="mujoco", backend_options={"payload": {"mass": 1.0}})
    zero = torch.zeros(1, robot.n_joints)
    for _ in range(5):
        a, b = still.step(zero), loaded.step(zero)
    assert float((a - still._theta0).abs().max()) < 1e-6
    assert float((b - loaded._theta0).abs().max()) > 1e-3


def test_batched_robots_equal_looped_ones_with_per_robot_mismatch():
    robot = _robot("ur5")
    options = [{"damping": 0.0}, {"damping": 2.0, "link_mass_scale": {"wrist_3_link": 3.0}}, {"payload": {"mass": 0.5}}]
    batch = Plant(robot, backend="mujoco", batch_size=3, backend_options=options)
    singles = [Plant(robot, backend="mujoco", backend_options=o) for o in options]
    U = _inputs(robot, 0.5, seed=3)
    for u in U:
        got = batch.step(u)
        for b, p in enumerate(singles):
            torch.testing.assert_close(got[b : b + 1], p.step(u), atol=1e-12, rtol=0)
    assert float((got[0] - got[1]).abs().max()) > 1e-4  # the mismatch differs per robot


def test_a_box_stops_the_arm_and_is_reported():
    """A box in the arm's way: the joint motion stops at it, the contact is counted, the force is
    finite and the contact point lies on the box's surface."""
    robot = _robot("panda")
    plant = Plant(robot, backend="mujoco")
    free = Plant(robot, backend="mujoco")
    ee = robot.kinematics.ee_position(plant.theta)[0].numpy()
    center = ee + np.array([0.0, 0.0, -0.12])  # below the hand
    half = np.array([0.1, 0.1, 0.05])
    plant.backend.set_obstacles(center[None, None], half[None, None], np.zeros((1, 0)))
    push = torch.zeros(1, robot.n_joints)
    push[0, 3] = -5.0  # the elbow lowers the hand
    touched, points = [], []
    for _ in range(10):
        plant.step(push)
        free.step(push)
        c = plant.backend.contacts
        touched.append(bool(c["obstacle"][0]))
        assert (float(c["force"][0]) > 0) == touched[-1]
        if touched[-1]:
            points.append(c["point"][0])
    assert sum(touched) >= 5
    assert np.all(np.abs(np.array(points) - center) <= half + 0.01)  # on the box's surface
    lowest = robot.kinematics.ee_position(plant.theta)[0, 2].item()
    assert lowest > center[2] + half[2] - 0.02  # stopped at the top face, within the contact softness
    assert robot.kinematics.ee_position(free.theta)[0, 2].item() < center[2] - half[2]  # the free arm goes through


def test_moving_sphere_follows_its_motion_and_appears_late():
    robot = _robot("panda")
    plant = Plant(robot, backend="mujoco")
    ee = robot.kinematics.ee_position(plant.theta)[0].numpy()

    def centers(times):  # a sphere on the hand from t = 0.3 s on, absent before
        out = np.tile(ee, (1, len(times), 1, 1))
        out[:, np.asarray(times) < 0.3] = np.nan
        return out

    plant.backend.set_obstacles(np.zeros((1, 0, 3)), np.zeros((1, 0, 3)), np.array([[0.05]]), centers,
                                clock=lambda: plant.time)
    seen = []
    for _ in range(5):
        plant.step(torch.zeros(1, robot.n_joints))
        seen.append(bool(plant.backend.contacts["obstacle"][0]))
    assert seen[:4] == [False, False, False, True]  # absent (parked far away) until it appears


def test_mujoco_missing_exits_with_the_install_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(RobotConfigError, match=r"pip install 'nnmpc\[mujoco\]'"):
        Plant(_robot("paper4dof"), backend="mujoco")


def test_bad_mjcf_is_a_user_error_naming_the_file(tmp_path: Path):
    robot = _robot("paper4dof")
    missing = tmp_path / "nope.xml"
    with pytest.raises(RobotConfigError, match="nope.xml"):
        Plant(robot, backend="mujoco", backend_options={"mjcf": str(missing)})
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body>")
    with pytest.raises(RobotConfigError, match="broken.xml"):
        Plant(robot, backend="mujoco", backend_options={"mjcf": str(broken)})


def test_user_mjcf_maps_joints_by_name(tmp_path: Path):
    from nnmpc.robot.backends.mujoco_backend import build_arm_xml

    robot = _robot("ur5")
    text = build_arm_xml(robot)
    for k, name in enumerate(robot.description.joint_names):
        text = text.replace(f'name="{name}"', f'name="j{k}"')
    path = tmp_path / "arm.xml"
    path.write_text(text)
    names = [f"j{k}" for k in range(robot.n_joints)]
    mine = Plant(robot, backend="mujoco", backend_options={"mjcf": str(path), "joint_names": names})
    ref = Plant(robot, backend="mujoco")
    for u in _inputs(robot, 0.3):
        torch.testing.assert_close(mine.step(u), ref.step(u), atol=1e-12, rtol=0)
    with pytest.raises(RobotConfigError, match="do not map"):
        Plant(robot, backend="mujoco", backend_options={"mjcf": str(path)})
    with pytest.raises(RobotConfigError, match="joint_names"):
        Plant(robot, backend="mujoco", backend_options={"mjcf": str(path), "joint_names": names[:2]})


@pytest.mark.parametrize(("options", "key"), [
    ({"timestep": -1.0}, "timestep"), ({"integrator": "verlet"}, "integrator"),
    ({"payload": {"mass": -1}}, "payload.mass"), ({"damping": [1.0]}, "damping"), ({"bogus": 1}, "bogus")])
def test_bad_options_name_their_key(options, key):
    with pytest.raises(RobotConfigError, match=f"plant.mujoco.*{key}"):
        Plant(_robot("ur5"), backend="mujoco", backend_options=options)


@pytest.mark.parametrize(("argv", "needle"), [
    (["plant.mujoco.mjcf=/no/such/arm.xml"], "/no/such/arm.xml"),
    (["plant.mujoco.payload.mass={uniform:[1,0]}"], "plant.mujoco.payload.mass"),
])
def test_runner_user_errors_exit_2_naming_the_key_or_file(argv, needle, tmp_path, monkeypatch, capsys):
    from nnmpc import runner

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setattr(sys, "argv", ["nnmpc-run", "plant.backend=mujoco", "scenario.duration=1.0", "progress=false",
                                      "logger.enabled=false", f"run_dir={tmp_path / 'run'}", *argv])
    with pytest.raises(SystemExit) as info:
        runner.main()
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err


def test_campaign_draws_the_mismatch_per_robot():
    from nnmpc.sim.world import plant_options

    plant = {"backend": "mujoco", "mujoco": {"payload": {"mass": {"uniform": [0.0, 2.0]}}, "damping": [0.5, 0, 0, 0]}}
    drawn: list[dict[str, float]] = []
    many = plant_options(plant, seed=7, robots=[0, 1, 2], drawn=drawn)
    one = plant_options(plant, seed=7, robots=[2])
    assert many is not None and one is not None
    masses = [o["payload"]["mass"] for o in many]
    assert len(set(masses)) == 3 and all(0.0 <= m < 2.0 for m in masses)
    assert one[0] == many[2]  # robot 2's draw does not depend on the others
    assert [d["plant.mujoco.payload.mass"] for d in drawn] == masses
    assert plant_options({**plant, "backend": "pinocchio"}, 7, [0]) is None


def test_payload_weighs_at_the_end_effector():
    """The payload's gravity torque is J_p(θ)ᵀ m g at the end effector (J_p by central differences
    of nnmpc's forward kinematics, error O(1e-10))."""
    robot = _robot("panda")
    mass = 1.5
    plain = Plant(robot, backend="mujoco").backend
    loaded = Plant(robot, backend="mujoco", backend_options={"payload": {"mass": mass}}).backend
    theta = np.asarray(robot.run_defaults["theta0"]) + 0.1
    torques = []
    for backend in (plain, loaded):
        zero = torch.zeros(1, robot.n_joints, dtype=torch.float64)
        params = PlantParameters(robot.link_masses[None], 1 + zero)
        backend.advance(torch.tensor(theta)[None], zero, zero, params, 0.01, 1)
        model = next(iter(backend._models.values()))
        data = mujoco.MjData(model)
        data.qpos[:] = theta
        mujoco.mj_forward(model, data)
        torques.append(data.qfrc_bias.copy())
    eps = 1e-6
    J = np.stack([(robot.kinematics.ee_position(torch.tensor(theta + eps * e)[None])
                   - robot.kinematics.ee_position(torch.tensor(theta - eps * e)[None]))[0].numpy() / (2 * eps)
                  for e in np.eye(robot.n_joints)], axis=1)  # (3, n)
    np.testing.assert_allclose(torques[1] - torques[0], J.T @ np.array([0.0, 0.0, mass * robot.gravity]), atol=1e-6)


def test_plant_mismatch_and_payload_match_the_built_in_plant():
    """The plant's own mismatch (scenario.mismatch: payload at the end effector, viscous friction
    and armature factors) and the plant.mujoco payload knob (at offset 0) give MuJoCo the motion of
    the built-in plant with the same mismatch (RK4 at the same step, no contacts): 1e-9 rad."""
    robot = _robot("panda")
    mismatch = PlantMismatch(payload=1.0, viscous_scale=2.0, armature_scale=0.5)
    rk4 = {**NO_CONSTRAINTS, "integrator": "rk4", "timestep": 1.0}
    ref = Plant(robot, backend="pinocchio", joint_stops=False)
    mj = Plant(robot, backend="mujoco", backend_options=rk4)
    for p in (ref, mj):
        p.set_mismatch(mismatch)
    knob = Plant(robot, backend="mujoco", backend_options={**rk4, "payload": {"mass": 1.0}})
    knob.set_mismatch(PlantMismatch(viscous_scale=2.0, armature_scale=0.5))
    free = Plant(robot, backend="pinocchio", joint_stops=False)
    for u in _inputs(robot, 1.0, seed=5):
        a, b, c, d = ref.step(u), mj.step(u), knob.step(u), free.step(u)
    assert float((a - b).abs().max()) <= 1e-9
    assert float((a - c).abs().max()) <= 1e-9
    assert float((a - d).abs().max()) > 1e-2  # the mismatch matters


def test_recording_has_the_contact_points_and_force(tmp_path: Path):
    from rerun.chunk import RrdReader

    from nnmpc.viz import RerunLogger

    lg = RerunLogger(tmp_path / "run.rrd")
    for k, (point, force) in enumerate([([0.1, 0.2, 0.3], 12.0), ([np.nan] * 3, 0.0), ([0.2, 0.2, 0.3], 3.0)]):
        lg.set_step(k, 0.1 * k)
        lg.log_contacts(np.array(point), force, self_contact=k == 2)
    lg.close()
    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "run.rrd").stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert rows.get("/plots/contact/force_N") == 3 and rows.get("/plots/contact/self") == 3
    assert rows.get("/world/contacts") == 3  # two sets of points and one clear
