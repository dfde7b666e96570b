"""The recording of a closed-loop run holds the listed entities (read back with read_recording),
its series are named by the robot, the layout frames the scene; the loop's new history keys hold
the values their definitions give (Theorem 1's bound, the link-obstacle distance table)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from nnmpc.runner import CONF_DIR, run
from nnmpc.viz import JointLabels, RerunLogger, read_recording
from nnmpc.viz.blueprint import FIELD_OF_VIEW, camera_for, panels

N_SAMPLES = 6  # scenario.duration=3 at T = 0.5 s


def _cfg(run_dir: Path, *overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=[*overrides, "progress=false", f"run_dir={run_dir}"])


@pytest.fixture(scope="module")
def s2_run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("s2")
    run(_cfg(d, "experiment=paper_fig15", "scenario.duration=3"))
    return d


TEMPORAL = ["/world/robot/links", "/world/robot/ee", "/world/robot/ee_trace", "/world/desired/point",
            "/world/obstacles/sphere", "/world/prediction/ee", "/world/prediction/sphere",
            "/plots/tracking/D_P", "/plots/clearance/true", "/plots/clearance/predicted_min", "/plots/voltage/u",
            "/plots/joints/theta", "/plots/joint_velocity/theta_dot", "/plots/solver/solve_ms",
            "/plots/prediction/one_step_error", "/plots/forecast/sphere", "/plots/lyapunov/V_star",
            "/plots/ete/log10_EtE", "/plots/a_posteriori/eps", "/plots/a_posteriori/bound", "/plots/link_mass/m"]
STATIC = ["/world", "/world/desired/path", "/world/obstacles/cube_a"]


def test_recording_holds_every_listed_entity_once_per_sample(s2_run):
    rec = read_recording(s2_run / "run.rrd")
    for entity in TEMPORAL:
        assert entity in rec, (entity, rec.summary())
        assert rec[entity].rows == N_SAMPLES, (entity, rec[entity].rows)
        assert rec[entity].time_range("step") == (0, N_SAMPLES - 1)
        assert rec[entity].time_range("sim_time") == (0, int(0.5e9 * (N_SAMPLES - 1)))
    for entity in STATIC:
        assert rec[entity].is_static and rec[entity].static_rows == 1, entity  # logged once
    assert rec["/world"].archetypes == {"ViewCoordinates"}
    assert rec["/world/obstacles/sphere"].archetypes == {"Ellipsoids3D"}
    assert rec["/world/prediction/sphere"].archetypes == {"LineStrips3D", "Points3D"}  # forecast markers
    assert rec["/events"].rows >= 1 and "rectangle_dynamic" in str(rec["/events"].last_values["TextLog:text"])
    assert rec.blueprints == 1
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(s2_run / "run.rrd")],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_series_are_named_by_the_robot_one_based(s2_run):
    rec = read_recording(s2_run / "run.rrd")
    names = {e: rec[e].static_value("SeriesLines:names") for e in
             ("/plots/voltage/u", "/plots/joints/theta", "/plots/a_posteriori/eps", "/plots/a_posteriori/bound")}
    assert names["/plots/voltage/u"] == ["V1", "V2", "V3", "V4"]
    assert names["/plots/joints/theta"] == ["θ1", "θ2", "θ3", "θ4"]
    assert names["/plots/a_posteriori/eps"] == ["|ε1|", "|ε2|", "|ε3|", "|ε4|"]
    assert names["/plots/a_posteriori/bound"] == ["λ|e1|", "λ|e2|", "λ|e3|", "λ|e4|"]


def test_scene_is_z_up_and_spheres_translucent(s2_run):
    import rerun as rr

    rec = read_recording(s2_run / "run.rrd")
    z_up = [d.value for d in rr.components.ViewCoordinates.RIGHT_HAND_Z_UP.coordinates]  # x right, y forward, z up
    assert rec["/world"].static_value("ViewCoordinates:xyz") == [z_up]
    rgba = rec["/world/obstacles/sphere"].last_values["Ellipsoids3D:colors"][0]
    assert (rgba & 0xFF) < 255  # alpha below opaque: the forecast inside stays visible


def test_a_posteriori_error_is_within_theorem_1_bound(s2_run):
    ts = np.load(s2_run / "timeseries.npz")
    eps, bound = ts["a_posteriori_error"], ts["error_bound"]
    assert np.isnan(eps[:2]).all()  # the first two samples have no update yet
    # λ|e| with e = θ(k) − θ̂(k), θ̂(k) the prediction made at k−1 (λ = 0.9 in conf/adaptation/lyapunov.yaml)
    e = np.abs(ts["theta"][2:] - ts["theta_pred_next"][1:-1])
    np.testing.assert_allclose(bound[2:], 0.9 * e, rtol=1e-9, atol=1e-15)
    assert (eps[2:] < bound[2:]).all()


def test_no_bound_without_the_lyapunov_law(tmp_path):
    run(_cfg(tmp_path, "scenario=reach", "scenario.duration=1.5", "adaptation=sgd"))
    ts = np.load(tmp_path / "timeseries.npz")
    assert np.isnan(ts["a_posteriori_error"]).all() and np.isnan(ts["error_bound"]).all()
    rec = read_recording(tmp_path / "run.rrd")
    assert "/plots/a_posteriori/eps" not in rec and "/plots/forecast/sphere" not in rec
    assert ts["link_distances"].shape == (3, 4, 0)  # S0: no obstacles


def test_link_distance_table_gives_the_true_clearance(s2_run):
    ts = np.load(s2_run / "timeseries.npz")
    d = ts["link_distances"]
    assert d.shape == (N_SAMPLES, 4, 2)  # 4 capsules × (sphere, cube_a)
    d_min = d.min(axis=(1, 2))
    assert d_min[0] == pytest.approx(ts["clearance"][0], rel=1e-9)  # at t = 0: the state at θ0
    # later, clearance[k] is the minimum over the RK4 nodes of the period [t_{k-1}, t_k], whose
    # end points are the states at samples k-1 and k
    assert (d_min[1:] >= ts["clearance"][1:] - 1e-12).all() and (d_min[:-1] >= ts["clearance"][1:] - 1e-12).all()
    assert (d_min[1:] - ts["clearance"][1:]).min() < 0.01  # and it is not far below both


def test_log_robot_takes_one_radius_per_capsule(tmp_path):
    rng = np.random.default_rng(1)
    lg = RerunLogger(tmp_path / "r.rrd")
    radii = np.array([0.05, 0.04, 0.04, 0.03, 0.03, 0.02])  # six capsules on four links
    lg.set_step(0, 0.0)
    lg.log_robot(rng.normal(size=(6, 2, 3)), radii)
    lg.set_step(1, 0.5)
    with pytest.raises(ValueError, match="4 radii for 6 capsules"):
        lg.log_robot(rng.normal(size=(6, 2, 3)), radii[:4])
    lg.log_robot(rng.normal(size=(6, 2, 3)), 0.07)
    lg.close()
    rec = read_recording(tmp_path / "r.rrd")
    assert rec["/world/robot/links"].rows == 2
    np.testing.assert_allclose(rec["/world/robot/links"].last_values["Capsules3D:radii"], [0.07] * 6, rtol=1e-6)


def test_read_recording_names_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.rrd"):
        read_recording(tmp_path / "nothing.rrd")
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording at all" * 10)
    with pytest.raises(ValueError, match="bad.rrd"):
        read_recording(bad)


@pytest.mark.parametrize(("name", "symbol", "group", "title"), [
    ("voltage", "V", "voltage", "voltages (V)"), ("torque", "τ", "torque", "torques (N m)"),
    ("hydraulic", "u", "input", "inputs u")])
def test_labels_follow_the_actuator_not_the_paper(name, symbol, group, title):
    lab = JointLabels(7, name, tuple(f"l{i}" for i in range(7)))
    assert lab.inputs == [f"{symbol}{i}" for i in range(1, 8)]
    assert lab.angles[-1] == "θ7" and lab.input_group == group and lab.input_title == title
    assert lab.links == [f"l{i}" for i in range(7)]
    groups = [p.group for p in panels(lab, forecasts=False, a_posteriori=False, link_mass=False)]
    assert group in groups and "forecast" not in groups and "a_posteriori" not in groups and "ete" in groups


def test_camera_sees_every_scene_point():
    rng = np.random.default_rng(0)
    for _ in range(20):
        pts = rng.normal(size=(50, 3)) * rng.uniform(0.1, 2.0, size=3) + rng.normal(size=3)
        cam = camera_for(pts)
        eye, target = np.array(cam.position), np.array(cam.look_target)
        axis = (target - eye) / np.linalg.norm(target - eye)
        rays = (pts - eye) / np.linalg.norm(pts - eye, axis=1, keepdims=True)
        angles = np.arccos(np.clip(rays @ axis, -1, 1))
        assert angles.max() <= FIELD_OF_VIEW / 2 + 1e-9
        assert eye[2] > target[2]  # from above
    assert math.isfinite(camera_for(np.full((3, 3), np.nan)).position[0])  # no finite point: still an eye
