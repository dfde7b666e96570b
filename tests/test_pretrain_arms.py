"""Pretraining for any arm (issue 12): the feedback excitation of torque-driven arms, the automatic
choices by actuator, a tiny pretraining of the UR5 from its robot config (its sample time and
horizon), the actuator in the checkpoint signature, and the robot's own packaged checkpoint."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.predictors.checkpoint import (
    CheckpointMismatchError,
    load_checkpoint,
    packaged_checkpoint_path,
    robot_checkpoint_path,
    robot_signature,
)
from nnmpc.predictors.factory import learned_model
from nnmpc.robot import build_robot
from nnmpc.runner import CONF_DIR
from nnmpc.validation import ConfigError
from train.config import validate_pretrain_config
from train.data import Feedback, auto_excitation, collect_trajectories, one_step_pairs
from train.pretrain import auto_inputs, pretrain

F64 = torch.float64


@pytest.fixture(scope="module")
def panda():
    return build_robot("panda")


def test_automatic_choices_follow_the_actuator(panda):
    paper = build_robot()
    assert (auto_excitation(paper), auto_inputs(paper)) == ("open_loop", "paper+prev_voltage")
    assert (auto_excitation(panda), auto_inputs(panda)) == ("feedback", "all+prev")


def test_feedback_excitation_is_bounded_seeded_and_exciting(panda):
    kw = {"sample_time": 0.1, "kinds": {"piecewise": 0.5, "per_sample": 0.5}, "limit_margin": 0.25,
          "excitation": "feedback", "feedback": Feedback(spread=1.0, amplitude=(0.003, 0.1), hold=(1, 5))}
    a = collect_trajectories(panda, 12, 30, seed=4, **kw)
    b = collect_trajectories(panda, 12, 30, seed=4, **kw)
    assert a.theta.shape == (12, 31, 7) and a.u.shape == (12, 30, 7)
    assert torch.equal(a.theta, b.theta) and torch.equal(a.u, b.u)
    assert bool((a.u.abs() <= panda.u_max + 1e-12).all())
    lo, hi = panda.description.lower, panda.description.upper
    assert float(((a.theta < lo) | (a.theta > hi)).float().mean()) < 0.01
    speed = (a.theta[:, 1:] - a.theta[:, :-1]).abs() / 0.1
    v_max = float(panda.description.velocity_limits.max())
    assert float(speed.median()) > 0.02 and float(speed.quantile(0.99)) < 3 * v_max
    # every joint is excited by every pattern: inputs vary within trajectories
    assert bool((a.u.std(1) > 0).all())
    # with the robot's own gravity compensation a computed-torque PD needs no G: small commands
    th, _, u, _, _ = one_step_pairs(a)
    assert float(u.abs().median()) < 0.05 * float(panda.u_max.max())


def test_feedback_needs_no_compensation_either(panda):
    plain = build_robot("panda", actuator={"type": "torque", "gravity_compensation": False})
    d = collect_trajectories(plain, 6, 20, seed=1, sample_time=0.1, excitation="feedback",
                             feedback=Feedback(spread=0.5))
    G = plain.dynamics.gravity(d.theta[:, :-1].reshape(-1, 7)).reshape(6, 20, 7)
    # the data-collection controller holds the arm: its torques follow gravity
    assert float((d.u - G).abs().mean()) < 0.2 * float(G.abs().mean())
    with pytest.raises(ValueError, match="data.excitation"):
        collect_trajectories(plain, 2, 3, seed=0, sample_time=0.1, excitation="wild")


@pytest.mark.parametrize(("override", "key"), [
    ("model.inputs=everything", "model.inputs"), ("data.excitation=wild", "data.excitation"),
    ("data.feedback.amplitude=[0.5,0.1]", "data.feedback.amplitude"),
    ("data.feedback.spread=-1", "data.feedback.spread"), ("data.feedback.hold=[0,3]", "data.feedback.hold"),
])
def test_bad_pretraining_values_name_the_key(override, key):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("pretrain", overrides=["robot=panda", override])
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate_pretrain_config(cfg)


def test_tiny_pretraining_of_the_ur5_takes_its_sampling_from_the_robot(tmp_path):
    ckpt = tmp_path / "ur5_tiny.pt"
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("pretrain", overrides=["robot=ur5", "data.n_train=8", "data.n_val=4", "data.steps=14",
                                             "train.iterations=20", "train.lbfgs_iterations=3",
                                             "train.multistep_iterations=3", "train.log_every=10",
                                             f"output.checkpoint={ckpt}"])
    assert cfg.sample_time == 0.1 and cfg.eval.horizon == 10 and cfg.train.multistep_horizon == 10
    out = pretrain(cfg, out_dir=tmp_path)
    assert len(out["metrics"]["10_step_rmse"]) == 6
    ur5 = build_robot("ur5")
    model, raw = load_checkpoint(ckpt, ur5, 0.1)
    assert model.n_joints == 6 and model.inputs == "all+prev" and model.n_inputs == 24
    assert raw["robot"]["actuator"] == ur5.actuator.constants() and "v_max" not in raw["robot"]
    # another sample time, another robot or another actuator setting: refused, naming the field
    with pytest.raises(CheckpointMismatchError, match="sample_time"):
        load_checkpoint(ckpt, ur5, 0.05)
    with pytest.raises(CheckpointMismatchError, match="n_joints"):
        load_checkpoint(ckpt, build_robot("panda"), 0.1)
    with pytest.raises(CheckpointMismatchError, match="actuator"):
        load_checkpoint(ckpt, build_robot("ur5", actuator={"type": "torque", "armature": 0.2}), 0.1)


def test_signatures_of_dc_motor_arms_keep_their_fields():
    sig = robot_signature(build_robot(), 0.5)
    assert {"gear_ratios", "motors", "v_max"} <= set(sig) and "actuator" not in sig


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_each_arm_has_its_own_packaged_checkpoint(name):
    robot = build_robot(name)
    path = robot_checkpoint_path(robot)
    assert path == packaged_checkpoint_path(f"{name}.pt") and path.is_file()
    model = learned_model(robot, float(robot.run_defaults["sample_time"]), n_instances=2)
    assert model.n_joints == robot.n_joints and model.n_instances == 2 and model.couples_inputs
