"""Checkpoints with the input option (paper vs paper+prev_voltage) and the packaged ones."""

from __future__ import annotations

import pytest
import torch

from nnmpc.predictors.checkpoint import (
    DEFAULT_NAME,
    PAPER_INPUTS_NAME,
    CheckpointMismatchError,
    load_checkpoint,
    load_default_predictor,
    packaged_checkpoint_path,
    resolve_checkpoint_path,
    robot_signature,
    save_checkpoint,
)
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.robot import build_robot

F64 = torch.float64
PREV = "paper+prev_voltage"


@pytest.fixture(scope="module")
def robot():
    return build_robot()


def _inputs(seed=0, batch=2, horizon=4):
    g = torch.Generator().manual_seed(seed)
    th = torch.randn(batch, 4, generator=g, dtype=F64)
    v = 10 * torch.randn(batch, horizon, 4, generator=g, dtype=F64)
    vp = 10 * torch.randn(batch, 4, generator=g, dtype=F64)
    return th, th - 0.1, v, vp


def test_prev_voltage_round_trip(tmp_path, robot):
    g = torch.Generator().manual_seed(3)
    m = JointMLPPredictor(inputs=PREV, dtype=F64, generator=g, in_scale=torch.full((10,), 3.0))
    path = save_checkpoint(tmp_path / "prev.pt", m, robot_signature(robot, 0.5))
    raw = torch.load(path, weights_only=True)
    assert raw["model"]["inputs"] == PREV
    loaded, _ = load_checkpoint(path, robot, 0.5, inputs=PREV, n_instances=2)
    assert loaded.uses_previous_input and loaded.n_instances == 2
    torch.testing.assert_close(loaded.in_scale, torch.full((4, 10), 3.0, dtype=F64))
    th, tp, v, vp = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(loaded.rollout(th, tp, v, vp), m.rollout(th, tp, v, vp))


def test_mismatched_inputs_refused(tmp_path, robot):
    prev = save_checkpoint(
        tmp_path / "prev.pt", JointMLPPredictor(inputs=PREV), robot_signature(robot, 0.5)
    )
    paper = save_checkpoint(tmp_path / "paper.pt", JointMLPPredictor(), robot_signature(robot, 0.5))
    with pytest.raises(CheckpointMismatchError, match=r"inputs='paper\+prev_voltage'.*'paper'"):
        load_checkpoint(prev, robot, 0.5, inputs="paper")
    with pytest.raises(CheckpointMismatchError, match="inputs='paper', expected 'paper"):
        load_checkpoint(paper, robot, 0.5, inputs=PREV)
    # a checkpoint whose declared inputs contradict its weights is refused on the shapes
    raw = torch.load(paper, weights_only=True)
    raw["model"]["inputs"] = PREV
    torch.save(raw, tmp_path / "lying.pt")
    with pytest.raises(CheckpointMismatchError, match=r"W1: checkpoint \(4, 10, 9\)"):
        load_checkpoint(tmp_path / "lying.pt", robot, 0.5)
    raw["model"]["inputs"] = "everything"
    torch.save(raw, tmp_path / "unknown.pt")
    with pytest.raises(CheckpointMismatchError, match="everything"):
        load_checkpoint(tmp_path / "unknown.pt", robot, 0.5)


def test_checkpoint_without_inputs_field_is_paper(tmp_path, robot):
    """Checkpoints written before the option existed load as the paper's 9 inputs."""
    path = save_checkpoint(tmp_path / "old.pt", JointMLPPredictor(), robot_signature(robot, 0.5))
    raw = torch.load(path, weights_only=True)
    del raw["model"]["inputs"]
    torch.save(raw, tmp_path / "legacy.pt")
    model, _ = load_checkpoint(tmp_path / "legacy.pt", robot, 0.5, inputs="paper")
    assert not model.uses_previous_input and model.n_inputs == 9


def test_packaged_checkpoints(robot):
    default = load_default_predictor(robot=robot, sample_time=0.5)
    paper = load_default_predictor(robot=robot, sample_time=0.5, name=PAPER_INPUTS_NAME)
    assert not paper.uses_previous_input and paper.target == default.target
    raw = torch.load(packaged_checkpoint_path(DEFAULT_NAME), weights_only=True)
    assert raw["model"]["inputs"] == default.inputs
    # a bare name selects a packaged checkpoint (``model.checkpoint=paper4dof_paper_inputs.pt``)
    assert resolve_checkpoint_path(PAPER_INPUTS_NAME) == packaged_checkpoint_path(PAPER_INPUTS_NAME)
    model, _ = load_checkpoint(PAPER_INPUTS_NAME, robot, 0.5, inputs="paper")
    th, tp, v, vp = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(model.rollout(th, tp, v), paper.rollout(th, tp, v))
        r = default.rollout(th, tp, v, vp)
    assert r.shape == (2, 4, 4) and bool(torch.isfinite(r).all())
    with pytest.raises(FileNotFoundError, match="train.pretrain"):
        load_default_predictor(name="nope.pt")
