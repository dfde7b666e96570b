"""Offline pretraining app and joint-predictor checkpoints (docs/model.md#pretraining)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.predictors.checkpoint import (
    CheckpointMismatchError,
    default_checkpoint_path,
    load_checkpoint,
    load_default_predictor,
    robot_signature,
    save_checkpoint,
)
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.robot import build_robot
from train.data import EXCITATION_KINDS, collect_trajectories, horizon_windows, one_step_pairs, split_by_kind
from train.pretrain import pretrain

CONF = str(Path(__file__).resolve().parents[1] / "conf")
F64 = torch.float64
T = 0.5  # s: the paper arm's sample time (conf/robot/paper4dof.yaml)


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module", params=["paper+prev_voltage", "paper"])
def tiny_run(request, tmp_path_factory, robot):
    out = tmp_path_factory.mktemp("pretrain")
    overrides = [
        f"model.inputs={request.param}",
        "data.n_train=6",
        "data.n_val=3",
        "data.steps=12",
        "train.iterations=30",
        "train.lbfgs_iterations=5",
        "train.multistep_iterations=3",
        "train.multistep_lbfgs_iterations=2",
        "train.log_every=10",
    ]
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(config_name="pretrain", overrides=overrides)
    return pretrain(cfg, out_dir=out), out


def test_collected_data_respects_limits_and_is_seeded(robot):
    a = collect_trajectories(robot, 8, 40, seed=3, sample_time=T)
    b = collect_trajectories(robot, 8, 40, seed=3, sample_time=T)
    c = collect_trajectories(robot, 8, 40, seed=4, sample_time=T)
    assert a.theta.shape == (8, 41, 4) and a.u.shape == (8, 40, 4)
    assert torch.equal(a.theta, b.theta) and torch.equal(a.u, b.u)
    assert not torch.equal(a.theta, c.theta)
    assert float(a.u.abs().max()) <= robot.v_max
    upper = robot.description.upper.to(F64)
    assert bool((a.theta.abs() <= upper).all())
    # piecewise constant: far fewer switches than samples
    switches = (a.u[:, 1:] != a.u[:, :-1]).float().mean()
    assert 0.02 < float(switches) < 0.5


def test_pairs_and_windows_align(robot):
    d = collect_trajectories(robot, 2, 10, seed=0, sample_time=T)
    th, tp, v, vp, nxt = one_step_pairs(d)
    assert th.shape == (2 * 9, 4)
    torch.testing.assert_close(th[0], d.theta[0, 1])
    torch.testing.assert_close(tp[0], d.theta[0, 0])
    torch.testing.assert_close(v[0], d.u[0, 1])
    torch.testing.assert_close(vp[0], d.u[0, 0])
    torch.testing.assert_close(nxt[0], d.theta[0, 2])
    torch.testing.assert_close(vp[1], v[0])  # V(k−1) of sample 2 is V(k) of sample 1
    w = horizon_windows(d, 5)
    assert w.inputs.shape == (2 * 5, 5, 4) and w.future.shape == (2 * 5, 5, 4)
    torch.testing.assert_close(w.future[0], d.theta[0, 2:7])
    torch.testing.assert_close(w.inputs[0], d.u[0, 1:6])
    torch.testing.assert_close(w.u_prev[0], d.u[0, 0])
    torch.testing.assert_close(w.theta_prev[0], d.theta[0, 0])


def test_excitation_kinds(robot):
    """Each voltage pattern does what it says; a mixture splits rows by share."""
    n, k = 6, 30
    vmax = robot.v_max
    data = {
        # guard off (band far beyond the limits): the raw patterns
        kind: collect_trajectories(robot, n, k, seed=1, sample_time=T, kinds=kind, limit_margin=-1e3)
        for kind in EXCITATION_KINDS
    }
    for kind, d in data.items():
        assert d.u.shape == (n, k, 4) and float(d.u.abs().max()) <= vmax
        assert torch.equal(d.kind, torch.full((n,), EXCITATION_KINDS.index(kind)))

    def switch_rate(d):
        return float((d.u[:, 1:] != d.u[:, :-1]).float().mean())

    assert switch_rate(data["piecewise"]) < 0.5
    assert switch_rate(data["per_sample"]) > 0.95 and switch_rate(data["dither"]) > 0.95
    # bang-bang: one magnitude per trajectory and joint, both signs
    bang = data["bang_bang"].u
    torch.testing.assert_close(bang.abs(), bang.abs()[:, :1].expand_as(bang))
    assert float(((bang > 0).any(1) & (bang < 0).any(1)).double().mean()) > 0.5
    # random walk: steps much smaller than per-sample redraws (same seed: same amplitudes)
    walk_step = data["random_walk"].u.diff(dim=1).abs().median()
    iid_step = data["per_sample"].u.diff(dim=1).abs().median()
    assert float(walk_step) < 0.5 * float(iid_step)
    mix = collect_trajectories(
        robot, 10, 5, seed=0, sample_time=T, kinds={"piecewise": 0.5, "bang_bang": 0.3, "per_sample": 0.2}
    )
    counts = torch.bincount(mix.kind, minlength=len(EXCITATION_KINDS)).tolist()
    assert counts == [5, 2, 0, 3, 0]
    assert mix.of_kind("bang_bang").n_traj == 3
    train, val = split_by_kind(mix, {"piecewise": 0.5, "bang_bang": 0.3, "per_sample": 0.2}, 4, 0)
    assert train.n_traj == 6 and val.n_traj == 4
    assert sorted(val.kind.tolist()) == [0, 0, 1, 3]
    with pytest.raises(ValueError, match="data.kinds='chirp' is invalid: allowed one of"):
        collect_trajectories(robot, 2, 2, seed=0, sample_time=T, kinds="chirp")


def test_pretrain_writes_checkpoint_and_metrics(tiny_run, robot):
    res, out = tiny_run
    ckpt, metrics_path = Path(res["checkpoint"]), Path(res["metrics_path"])
    assert ckpt.exists() and metrics_path.exists() and ckpt.parent == out
    assert not list(out.glob(".*.tmp"))  # atomic write left no temporary file
    metrics = json.loads(metrics_path.read_text())
    for key in ("one_step_rmse", "5_step_rmse"):
        assert len(metrics["validation"][key]) == 4
        assert all(v > 0 for v in metrics["validation"][key])
    assert [h["phase"] for h in metrics["history"]] == ["adam"] * 3 + [
        "lbfgs",
        "multistep",
        "ms-lbfgs",
    ]
    # validation on the whole held-out set and on each excitation kind of the mix
    assert set(metrics["validation_by_kind"]) >= {"all", "piecewise"}
    assert metrics["validation_by_kind"]["all"] == metrics["validation"]
    trained = res["model"]
    model, raw = load_checkpoint(ckpt, robot, 0.5, inputs=trained.inputs)
    assert raw["versions"]["torch"] == torch.__version__
    assert raw["config"]["model"]["hidden"] == 10
    assert model.uses_previous_input == (raw["config"]["model"]["inputs"] == "paper+prev_voltage")
    # the loaded model reproduces the trained one
    g = torch.Generator().manual_seed(0)
    th = torch.randn(5, 4, generator=g, dtype=F64)
    v = torch.randn(5, 3, 4, generator=g, dtype=F64)
    vp = torch.randn(5, 4, generator=g, dtype=F64)
    with torch.no_grad():
        torch.testing.assert_close(model.rollout(th, th, v, vp), trained.rollout(th, th, v, vp))
    assert not model.W1.requires_grad and model.n_instances == 1


def test_checkpoint_round_trip_and_instances(tmp_path, robot):
    g = torch.Generator().manual_seed(1)
    m = JointMLPPredictor(target="angle", dtype=F64, generator=g, in_scale=torch.full((9,), 2.0))
    path = save_checkpoint(tmp_path / "m.pt", m, robot_signature(robot, 0.5), config={"a": 1})
    loaded, raw = load_checkpoint(path, robot, 0.5, n_instances=3, dtype=torch.float32)
    assert loaded.target == "angle" and loaded.n_instances == 3
    assert loaded.W1.dtype == torch.float32
    torch.testing.assert_close(loaded.in_scale, torch.full((4, 9), 2.0))
    for b in range(3):
        torch.testing.assert_close(loaded.w_out[b].double(), m.w_out[0].detach())
    assert raw["config"] == {"a": 1}


def test_mismatched_robot_refused(tmp_path, robot):
    m = JointMLPPredictor(dtype=F64)
    path = save_checkpoint(tmp_path / "m.pt", m, robot_signature(robot, 0.5))
    heavy = build_robot(link_masses=[1.0, 0.5, 0.4, 2.3])
    with pytest.raises(CheckpointMismatchError, match="link_masses"):
        load_checkpoint(path, heavy, 0.5)
    with pytest.raises(CheckpointMismatchError, match="sample_time"):
        load_checkpoint(path, robot, 0.25)
    geared = build_robot(actuator={"gear_ratios": [0.01, 0.01, 0.1, 0.05]})
    with pytest.raises(CheckpointMismatchError, match="gear_ratios"):
        load_checkpoint(path, geared, 0.5)
    with pytest.raises(CheckpointMismatchError, match="hidden"):
        load_checkpoint(path, robot, 0.5, hidden=12)
    with pytest.raises(CheckpointMismatchError, match="target"):
        load_checkpoint(path, robot, 0.5, target="angle")


def test_mismatched_shapes_refused(tmp_path, robot):
    m = JointMLPPredictor(dtype=F64)
    path = save_checkpoint(tmp_path / "m.pt", m, robot_signature(robot, 0.5))
    raw = torch.load(path, weights_only=True)
    raw["state_dict"]["W1"] = torch.zeros(4, 12, 9, dtype=F64)
    torch.save(raw, tmp_path / "bad.pt")
    with pytest.raises(
        CheckpointMismatchError, match=r"W1: checkpoint \(4, 12, 9\) vs model \(4, 10, 9\)"
    ):
        load_checkpoint(tmp_path / "bad.pt", robot, 0.5)
    raw["state_dict"]["W1"] = torch.zeros(4, 10, 9, dtype=F64)
    raw["model"]["n_joints"] = 3
    raw["state_dict"] = JointMLPPredictor(n_joints=3).state_dict()
    torch.save(raw, tmp_path / "three.pt")
    with pytest.raises(CheckpointMismatchError, match="n_joints=3"):
        load_checkpoint(tmp_path / "three.pt", robot, 0.5)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointMismatchError, match="not a joint-predictor checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_default_predictor_is_packaged_and_accurate(robot):
    assert default_checkpoint_path().exists()
    model = load_default_predictor(n_instances=2, robot=robot, sample_time=0.5)
    assert model.n_instances == 2 and model.target == "increment"
    # sanity on fresh plant data: one-step error well below the motion itself
    d = collect_trajectories(robot, 4, 20, seed=123, sample_time=T)
    th, tp, v, vp, nxt = one_step_pairs(d)
    single = load_default_predictor()
    with torch.no_grad():
        err = (single.step(th, tp, v, vp) - nxt).pow(2).mean(0).sqrt()
    motion = (nxt - th).pow(2).mean(0).sqrt()
    assert bool((err < 0.3 * motion).all()), (err, motion)
