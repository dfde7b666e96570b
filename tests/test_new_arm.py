"""An arm nnmpc does not ship, added with nothing but a config file (issue 12): a generated URDF of
a 3-link planar chain written to tmp_path, a robot YAML in a temp config directory (on Hydra's
search path), a checkpoint from a short pretraining of that robot, and a reach run with the
learned model that ends within 1 cm of the target."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.predictors.checkpoint import CheckpointNotFoundError, load_checkpoint
from nnmpc.runner import CONF_DIR, prepare, run
from train.pretrain import pretrain

LENGTHS = (0.4, 0.3, 0.2)  # m
MASSES = (1.0, 0.7, 0.4)  # kg


def planar_urdf(lengths=LENGTHS, masses=MASSES) -> str:
    """A 3-link chain in the x-z plane: three pitch joints (axis y), thin-rod links along x."""
    parts = ['<?xml version="1.0" encoding="utf-8"?>', '<robot name="planar3">', '<link name="base"/>']
    parent, origin = "base", "0 0 0"
    for i, (length, mass) in enumerate(zip(lengths, masses, strict=True), 1):
        inertia = mass * length**2 / 12
        parts += [
            f'<joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
            f'<origin xyz="{origin}" rpy="0 0 0"/><axis xyz="0 1 0"/>'
            '<limit lower="-2.9" upper="2.9" effort="50" velocity="3"/></joint>',
            f'<link name="l{i}"><inertial><origin xyz="{length / 2} 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="1e-4" iyy="{inertia}" izz="{inertia}" ixy="0" ixz="0" iyz="0"/></inertial></link>',
        ]
        parent, origin = f"l{i}", f"{length} 0 0"
    parts += ['<link name="tip"/>', f'<joint name="tip_joint" type="fixed"><parent link="{parent}"/>'
              f'<child link="tip"/><origin xyz="{origin}"/></joint>', "</robot>"]
    return "\n".join(parts)


ROBOT_YAML = """\
# A generated 3-link planar arm (the test's own robot): geared DC motors as the paper's.
_target_: nnmpc.robot.build_robot
urdf: {urdf}
ee_link: tip
actuator:
  type: dc_motor
  v_max: 24.0
  gear_ratios: [0.01, 0.02, 0.05]
  R_a: 6.51
  K_E: 0.7
  K_T: 0.5
  B_m: 6.4e-3
  J_m: 0.2
friction: {{D_v: 1.0, D_d: 0.0, smoothing: 0.01}}
capsules: chain
link_radius: 0.03
gravity: 9.81
link_masses: null
limits: null
sample_time: 0.5
horizon: 5
control_horizon: 2
theta0: [0.3, -0.6, -0.6]
"""

PRETRAIN = ["data.n_train=48", "data.n_val=8", "data.steps=40", "train.iterations=400", "train.lbfgs_iterations=40",
            "train.multistep_iterations=0", "train.log_every=200"]
TARGET = (0.55, 0.0, 0.25)


@pytest.fixture(scope="module")
def new_arm(tmp_path_factory):
    root = tmp_path_factory.mktemp("new_arm")
    urdf = root / "planar3.urdf"
    urdf.write_bytes(planar_urdf().encode())
    conf = root / "conf" / "robot"
    conf.mkdir(parents=True)
    (conf / "planar3.yaml").write_text(ROBOT_YAML.format(urdf=urdf))
    return root, [f"hydra.searchpath=[file://{root / 'conf'}]", "robot=planar3"]


def _compose(name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(name, overrides=overrides)


def test_a_new_arm_needs_only_a_config_file_and_a_pretraining(new_arm, tmp_path):
    root, robot = new_arm
    scenario = ["scenario=reach", f"scenario.reference.point={list(TARGET)}", "scenario.theta0=${robot.theta0}",
                "scenario.duration=15"]
    # before pretraining: the learned model refuses, naming how to make a checkpoint
    with pytest.raises(CheckpointNotFoundError, match="planar3"):
        prepare(_compose("config", [*robot, *scenario]))
    ckpt = root / "planar3.pt"
    summary = pretrain(_compose("pretrain", [*robot, *PRETRAIN, f"output.checkpoint={ckpt}"]), out_dir=root)
    model, raw = load_checkpoint(ckpt)
    assert model.n_joints == 3 and model.inputs == "paper+prev_voltage"  # auto for a DC-motor arm
    assert raw["robot"]["name"] == "planar3" and raw["robot"]["sample_time"] == 0.5
    assert all(math.isfinite(x) for x in summary["metrics"]["5_step_rmse"])
    cfg = _compose("config", [*robot, *scenario, f"model.checkpoint={ckpt}", f"run_dir={tmp_path}",
                              "progress=false", "logger.enabled=false"])
    metrics = run(cfg)
    final = torch.as_tensor(__import__("numpy").load(Path(tmp_path) / "timeseries.npz")["tracking_error"])
    assert metrics["samples"] == 30 and metrics["collisions"] == 0
    print("final errors (m):", final.reshape(-1)[-5:].tolist(), "RMSE", metrics["tracking_rmse_m"])
    assert float(final.reshape(-1)[-1]) < 0.01, final.reshape(-1)[-5:]
