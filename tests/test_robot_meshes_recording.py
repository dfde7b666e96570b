"""Arms drawn from their meshes (issue 12, item 7): a Panda run's recording holds one static Asset3D
per mesh under ``world/robot/meshes/<link>/<part>``, one posed Transform3D per moving link and
sample (the pose kinematics.frames gives, moving with the arm), the world-fixed base static, the
capsules still their own entity; the paper's arm logs no meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.robot import build_robot
from nnmpc.runner import CONF_DIR, run
from nnmpc.viz import RerunLogger, read_recording
from nnmpc.viz.scene import log_robot_meshes

SAMPLES = 4


def _run(run_dir: Path, sample_time: float, *overrides: str) -> Path:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*overrides, f"scenario.duration={SAMPLES * sample_time}",
                                           "progress=false", f"run_dir={run_dir}"])
    run(cfg)
    return run_dir / "run.rrd"


@pytest.fixture(scope="module")
def panda_run(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("panda"), 0.1, "experiment=panda_path")


def test_every_mesh_is_a_static_asset_under_its_link(panda_run):
    rec = read_recording(panda_run)
    robot = build_robot("panda")
    parts = [p for p in rec if p.startswith("/world/robot/meshes/") and p.count("/") == 5]
    assert len(parts) == len(robot.description.meshes) == 11
    for p in parts:
        assert rec[p].is_static and {"Asset3D", "Transform3D"} <= rec[p].archetypes, p
        path = rec[p].static_value("Asset3D:media_type")
        assert path is None or "stl" in str(path).lower() or "model" in str(path).lower()
    assert "/world/robot/meshes/panda_link7/panda_hand" in rec
    assert rec["/world/robot/meshes/panda_link0"].is_static  # the base, fixed to the world
    assert rec["/world/robot/links"].archetypes == {"Capsules3D"} and rec["/world/robot/links"].rows == SAMPLES


def test_links_are_posed_every_sample_by_the_kinematics(panda_run):
    rec = read_recording(panda_run)
    robot = build_robot("panda")
    theta = torch.as_tensor(np.load(panda_run.parent / "timeseries.npz")["theta"]).reshape(SAMPLES, -1)
    frames = robot.kinematics.frames(theta[-1:])
    start = robot.kinematics.frames(theta[:1])
    for j, name in enumerate(robot.description.link_names):
        e = rec[f"/world/robot/meshes/{name}"]
        assert e.rows == SAMPLES and e.time_range("step") == (0, SAMPLES - 1), name
        t = np.asarray(e.last_values["Transform3D:translation"][0])
        m = np.asarray(e.last_values["Transform3D:mat3x3"][0]).reshape(3, 3)
        np.testing.assert_allclose(t, frames.origins[0, j].numpy(), atol=1e-6)
        # rerun stores 3x3 matrices column-major
        np.testing.assert_allclose(m.T, frames.rotations[0, j].numpy(), atol=1e-6)
    # and they moved: the hand's frame at the end is not where it started
    assert float((frames.origins[0, -1] - start.origins[0, -1]).norm()) > 1e-4


def test_logger_places_a_mesh_with_its_transform_and_scale(tmp_path):
    lg = RerunLogger(tmp_path / "m.rrd")
    robot = build_robot("ur5")
    posed = log_robot_meshes(lg, robot.description)
    assert [link for _, link in posed] == list(range(6))
    T = np.eye(4)
    T[:3, 3] = (0.1, 0.2, 0.3)
    lg.log_mesh("world/robot/meshes/extra/part", robot.description.meshes[0].path, T, scale=(2.0, 2.0, 2.0))
    with pytest.raises(ValueError, match="entities"):
        lg.log_poses(["a", "b"], np.eye(3)[None], np.zeros((1, 3)))
    lg.close()
    rec = read_recording(tmp_path / "m.rrd")
    e = rec["/world/robot/meshes/extra/part"]
    np.testing.assert_allclose(e.static_value("Transform3D:translation")[0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.asarray(e.static_value("Transform3D:mat3x3")[0]), 2 * np.eye(3).reshape(-1))


def test_the_paper_arm_keeps_its_capsules_only(tmp_path):
    rec = read_recording(_run(tmp_path, 0.5, "experiment=paper_fig6"))
    assert not any(p.startswith("/world/robot/meshes") for p in rec)
    assert rec["/world/robot/links"].rows == SAMPLES
