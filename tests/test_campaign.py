"""Campaigns: B robots in one batched closed loop: results, seeds, equivalence with single runs,
the recording, shards and their merge."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from scipy import stats
from torch.utils._python_dispatch import TorchDispatchMode

import nnmpc
from nnmpc.aggregate import AggregateError, merge_shards
from nnmpc.runner import CONF_DIR, summary_table
from nnmpc.sim.campaign import Draw, draw_scenarios
from nnmpc.sim.closed_loop import run_closed_loop
from nnmpc.sim.metrics import aggregate, campaign_counts, summary_stats
from nnmpc.viz import read_recording

#: a short S0 with the target drawn per robot (no obstacles: fast)
REACH = ["scenario=reach", "scenario.duration=2", "progress=false",
         "scenario.reference.point=[0.5,{uniform:[0.2,0.4]},{uniform:[0.35,0.45]}]"]
#: timing keys: they differ between any two runs
TIMING = ("wall_time_s", "time_share", "solve_time_ms", "object_fit_time_ms_median", "run_dir")


def cfg_for(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=[*overrides, "progress=false"])


def test_summary_stats_match_closed_forms():
    s = summary_stats([1.0, 2.0, 3.0, 4.0, None, math.nan])
    half = stats.t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2
    assert s["n"] == 4 and s["undefined"] == 2
    assert s["mean"] == 2.5 and s["median"] == 2.5 and s["worst"] == 4.0
    assert s["p95"] == pytest.approx(np.percentile([1, 2, 3, 4], 95)) and s["p05"] == pytest.approx(1.15)
    assert s["ci95"] == pytest.approx([2.5 - half, 2.5 + half], rel=1e-12)
    assert summary_stats([1.0, 2.0], higher_is_better=True)["worst"] == 1.0
    one = summary_stats([3.0])
    assert one["mean"] == 3.0 and all(math.isnan(x) for x in one["ci95"])
    assert summary_stats([None])["n"] == 0
    robots = [{"collisions": 0, "solver_fallbacks": 2, "capture_time_s": 4.0},
              {"collisions": 3, "solver_fallbacks": 0, "capture_time_s": None},
              {"collisions": 1, "solver_fallbacks": 0, "capture_time_s": math.nan}]
    assert campaign_counts(robots) == {"robots": 3, "collided": 2, "fell_back": 1, "not_caught": 2}
    assert aggregate(robots)["capture_time_s"]["n"] == 1


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> nnmpc.api.RunResult:
    d = tmp_path_factory.mktemp("campaign")
    return nnmpc.run([*REACH, "campaign.robots=4", "campaign.record=2"], run_dir=d)


def test_a_campaign_holds_every_robot_and_the_aggregate(campaign):
    m, ts = campaign.metrics, campaign.timeseries
    assert m["job"] == "campaign" and m["complete"] is True and m["campaign"]["robots"] == 4
    robots = m["robots"]
    assert [r["robot"] for r in robots] == [0, 1, 2, 3]
    assert len({r["draw"]["scenario.reference.point[1]"] for r in robots}) == 4
    rmse = [r["tracking_rmse_m"] for r in robots]
    agg = m["aggregate"]["tracking_rmse_m"]
    assert agg["mean"] == pytest.approx(np.mean(rmse)) and agg["median"] == pytest.approx(np.median(rmse))
    assert agg["worst"] == max(rmse) and agg["n"] == 4
    assert m["counts"] == {"robots": 4, "collided": 0, "fell_back": 0}
    assert ts["t"].shape == (4,) and ts["theta"].shape == (4, 4, 4) and ts["tracking_error"].shape == (4, 4)
    assert ts["solve_time"].shape == (4, 4)  # shared by the batch, repeated per robot
    desired = ts["desired"][:, 0]
    assert np.allclose(desired[:, 1], [r["draw"]["scenario.reference.point[1]"] for r in robots])
    saved = json.loads((campaign.run_dir / "metrics.json").read_text())
    assert saved["robots"][2]["tracking_rmse_m"] == pytest.approx(rmse[2])
    table = summary_table(m)
    assert campaign.summary() == table
    assert table.splitlines()[0] == "campaign: 4 robots" and "tracking RMSE (cm)" in table
    assert table.splitlines()[-1] == "0 collided, 0 fell back"


def test_the_recording_shows_the_first_robots_and_the_aggregate(campaign):
    rec = read_recording(campaign.run_dir / "run.rrd")
    for b in (0, 1):
        assert rec[f"/world/robot_{b}/robot/links"].rows == 4
        assert rec[f"/world/robot_{b}"].archetypes == {"Transform3D"}
        assert rec[f"/plots/tracking/D_P/robot_{b}"].static_value("SeriesLines:names") == [f"D_P robot {b}"]
    assert "/world/robot_2/robot/links" not in rec and "/plots/tracking/D_P/robot_2" not in rec
    assert rec["/plots/campaign/tracking/median"].rows == 4 and rec["/plots/campaign/tracking/p95"].rows == 4
    ts = campaign.timeseries
    last = rec["/plots/campaign/tracking/median"].last_values["Scalars:scalars"]
    assert last == pytest.approx([np.median(ts["tracking_error"][:, -1])])


def test_the_recording_grows_with_record_not_with_robots(tmp_path):
    size = {}
    for robots, record in ((2, 1), (8, 1), (8, 3)):
        d = tmp_path / f"{robots}_{record}"
        nnmpc.run([*REACH, "scenario.duration=1", f"campaign.robots={robots}", f"campaign.record={record}",
                   "snapshot_seconds=1000"], run_dir=d)  # chunks cut by samples only, not by the clock
        size[robots, record] = (d / "run.rrd").stat().st_size
    assert abs(size[8, 1] - size[2, 1]) < 0.05 * size[2, 1]
    assert size[8, 3] > 1.4 * size[8, 1]  # two more robots' scenes and series


def test_seed_changes_a_single_run_only_through_its_distributions(tmp_path):
    runs = iter(range(100))

    def u(seed: int, *extra: str) -> np.ndarray:
        r = nnmpc.run(["scenario=reach", "scenario.duration=1.5", "progress=false", "logger.enabled=false",
                       f"seed={seed}", *extra], run_dir=tmp_path / str(next(runs)))
        assert r.timeseries["u"].shape == (3, 4)  # a single run: no robot axis
        return r.timeseries["u"]

    assert np.array_equal(u(0), u(1))
    drawn = "scenario.reference.point=[0.5,{uniform:[0.2,0.4]},0.4]"
    assert not np.allclose(u(0, drawn), u(1, drawn))
    assert np.array_equal(u(0, drawn), u(0, drawn))


def _robot_series(ts: dict, b: int | None) -> dict:
    skip = ("t", "solve_time", "forecast_time")
    return {k: (v if b is None else v[b]) for k, v in ts.items() if k not in skip}


#: what round-off gives between a robot of a campaign and its single run, per series (absolute;
#: the rest 1e-8). Products are formed so that a robot's rows do not depend on the batch
#: (nnmpc/linalg.py), so here they agree bit for bit; where a BLAS still rounds a row differently,
#: the NMPC's iterates (4 Gauss-Newton iterations, curvature floor 1e-6 of the largest) amplify a
#: relative 1e-15 in every matrix product to at most 1e-6 V in u, 1e-9 rad in θ, 3e-9 rad/s in θ̇,
#: 1e-8 rad in the predictions and 1e-9 in the cost over 4-6 s of S2 (robot 0 of the draws below,
#: the most sensitive; measured with :class:`LastBitNoise`), with the same solver decisions
#: (iterations, fallbacks, holds): these bounds leave a factor of 100.
TOLERANCE = {"u": 1e-4, "theta": 1e-7, "theta_dot": 3e-7, "predicted_theta": 1e-6, "horizon_error": 1e-6,
             "theta_pred_next": 1e-7, "cost": 1e-7, "v_star": 1e-7}
#: integer series: equal, not close
DECISIONS = ("iterations", "fallback", "held", "adapt_skipped")


def _assert_robot_is_single(tb: dict, b: int, ts: dict) -> None:
    for key, value in _robot_series(ts, None).items():
        got = _robot_series(tb, b)[key]
        assert np.array_equal(np.isnan(got), np.isnan(value)), key
        if key in DECISIONS or value.dtype.kind in "biu":
            assert np.array_equal(got, value), (b, key)
        else:
            tol = TOLERANCE.get(key, 1e-8)
            assert np.allclose(got, value, rtol=0, atol=tol, equal_nan=True), (b, key, np.nanmax(np.abs(got - value)))


class LastBitNoise(TorchDispatchMode):
    """Every matrix product's result (mm, addmm, bmm, baddbmm) scaled by 1 + 1e-15 in a
    pseudo-random half of its entries: a BLAS that rounds rows differently, on any machine."""

    OPS = (torch.ops.aten.mm.default, torch.ops.aten.addmm.default, torch.ops.aten.bmm.default,
           torch.ops.aten.baddbmm.default)

    def __init__(self, relative: float = 1e-15):
        super().__init__()
        self.relative, self.generator = relative, torch.Generator().manual_seed(1)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if func in self.OPS and out.is_floating_point():
            mask = torch.rand(out.shape, generator=self.generator, dtype=out.dtype) < 0.5
            out = torch.where(mask, out * (1.0 + self.relative), out)
        return out


def _s2_draws(duration: float):
    cfg = cfg_for("scenario=rectangle_dynamic", f"scenario.duration={duration}", "scenario.reference.hold=1",
                  "logger.enabled=false", "scenario.theta0=[{uniform:[-0.1,0.1]},{uniform:[0.5,0.7]},-1.2,0.6]",
                  "scenario.spheres.sphere.t0={uniform:[0,20]}",
                  "scenario.spheres.sphere.radius={uniform:[0.08,0.1]}",
                  "scenario.boxes.cube_a.center=[{uniform:[0.28,0.32]},-0.2,0.2]",
                  "scenario.boxes.cube_a.side={uniform:[0.12,0.14]}")
    return cfg, instantiate(cfg.robot), draw_scenarios(cfg, range(3))


def test_robot_b_of_a_campaign_is_its_single_run(tmp_path):
    """B = 3 draws of S2 (start posture, sphere phase and size, cube place and size: per-robot
    obstacle sizes), robot 1 alone with a solver fault and a joint dropout: each robot equals its
    single run (to :data:`TOLERANCE`; bit for bit where the products round rows alike)."""
    cfg, robot, draws = _s2_draws(6)
    faulty = dataclasses.replace(draws[1].scenario, faults={"solver_fault_at": [2.0], "joint_dropout": [[3.0, 3.5]]})
    draws[1] = Draw(1, faulty, draws[1].values)
    batch = run_closed_loop(cfg, tmp_path / "batch", progress=False, robot=robot, scenarios=draws)
    assert [r["solver_fallbacks"] for r in batch["robots"]] == [0, 1, 0]  # the fault fired in robot 1 only
    assert [r["measurement_holds"] for r in batch["robots"]] == [0, 1, 0]
    tb = dict(np.load(tmp_path / "batch" / "timeseries.npz"))
    for b, draw in enumerate(draws):
        single = run_closed_loop(cfg, tmp_path / f"single{b}", progress=False, robot=robot, scenarios=[draw])
        _assert_robot_is_single(tb, b, dict(np.load(tmp_path / f"single{b}" / "timeseries.npz")))
        assert batch["robots"][b]["tracking_rmse_m"] == pytest.approx(single["tracking_rmse_m"], rel=1e-8)
    assert not np.allclose(tb["theta"][0], tb["theta"][2])  # the draws differ


def test_a_campaign_whose_products_round_differently_stays_within_round_off(tmp_path):
    """The same with every matrix product of the campaign perturbed in its last bits
    (:class:`LastBitNoise`), as a BLAS that is not row-invariant would: the robots differ from
    their single runs by amplified round-off (:data:`TOLERANCE`), with the same decisions."""
    cfg, robot, draws = _s2_draws(4)
    with LastBitNoise():
        batch = run_closed_loop(cfg, tmp_path / "batch", progress=False, robot=robot, scenarios=draws)
    tb = dict(np.load(tmp_path / "batch" / "timeseries.npz"))
    single = run_closed_loop(cfg, tmp_path / "single", progress=False, robot=robot, scenarios=[draws[0]])
    ts = dict(np.load(tmp_path / "single" / "timeseries.npz"))
    assert not np.array_equal(tb["u"][0], ts["u"])  # the noise reached the inputs
    _assert_robot_is_single(tb, 0, ts)
    assert batch["robots"][0]["tracking_rmse_m"] == pytest.approx(single["tracking_rmse_m"], rel=1e-8)


def test_a_large_campaigns_schedule_takes_the_same_iterates(tmp_path, monkeypatch):
    """A campaign past pgn's JET_ROWS (values at the candidates, derivatives at the accepted
    points only) in blocks that split robots' rows (BLOCK_ROWS = 4 of 2 starts x 5 candidates
    per robot): each robot's output layer and offsets follow its rows, and the robots equal the
    campaign solved with every candidate's derivatives, to round-off (:data:`TOLERANCE`)."""
    from nnmpc.mpc.solvers.gauss_newton import ProjectedGaussNewton

    cfg, robot, draws = _s2_draws(3)
    run_closed_loop(cfg, tmp_path / "jets", progress=False, robot=robot, scenarios=draws)
    monkeypatch.setattr(ProjectedGaussNewton, "JET_ROWS", 8)
    monkeypatch.setattr(ProjectedGaussNewton, "BLOCK_ROWS", 4)
    run_closed_loop(cfg, tmp_path / "blocks", progress=False, robot=robot, scenarios=draws)
    jets, blocks = (dict(np.load(tmp_path / d / "timeseries.npz")) for d in ("jets", "blocks"))
    for b in range(3):
        _assert_robot_is_single(blocks, b, _robot_series(jets, b))


def _strip(robot: dict) -> dict:
    return {k: v for k, v in robot.items() if k not in TIMING}


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=0, abs_tol=1e-9)
    return a == b


def test_shards_merge_into_the_unsharded_campaign(tmp_path):
    whole = nnmpc.run([*REACH, "campaign.robots=3", "logger.enabled=false"], run_dir=tmp_path / "whole")
    shards = [nnmpc.run([*REACH, "campaign.robots=3", "campaign.shards=2", f"campaign.shard={i}",
                         "logger.enabled=false"], run_dir=tmp_path / "sweep" / str(i)) for i in range(2)]
    assert [[r["robot"] for r in s.metrics["robots"]] for s in shards] == [[0], [1, 2]]
    assert shards[0].timeseries["theta"].shape == (1, 4, 4)  # a shard of one robot keeps the robot axis
    out = merge_shards([tmp_path / "sweep"])  # the sweep directory stands for its runs
    assert out == tmp_path / "sweep" / "merged"
    merged = json.loads((out / "metrics.json").read_text())
    saved = json.loads((tmp_path / "whole" / "metrics.json").read_text())
    assert _close([_strip(r) for r in merged["robots"]], [_strip(r) for r in saved["robots"]])
    assert _close(merged["aggregate"], saved["aggregate"]) and merged["counts"] == saved["counts"]
    assert merged["campaign"]["robots"] == 3 and merged["complete"] is True and len(merged["shards"]) == 2
    ts = dict(np.load(out / "timeseries.npz"))
    for key, value in _robot_series(whole.timeseries, None).items():
        assert np.allclose(ts[key], value, rtol=0, atol=TOLERANCE.get(key, 1e-8), equal_nan=True), key
    from nnmpc.report import write_report

    paths = write_report(out)
    assert {p.name for p in paths} == {"campaign_metrics.png", "campaign_tracking.png"}


def test_merging_refuses_what_is_not_one_campaign(tmp_path):
    runs = {}
    shards = {"a": ["campaign.shard=0"], "b": ["campaign.shard=1"], "c": ["campaign.shard=1", "seed=5"]}
    for name, extra in shards.items():
        runs[name] = nnmpc.run([*REACH, "scenario.duration=1", "campaign.robots=2", "campaign.shards=2", *extra,
                                "logger.enabled=false"], run_dir=tmp_path / name).run_dir
    with pytest.raises(AggregateError, match=r"1 of the campaign's 2 robots are in none .*robots 1"):
        merge_shards([runs["a"]], tmp_path / "m1")
    with pytest.raises(AggregateError, match="not a shard of the same campaign.*seed=5"):
        merge_shards([runs["a"], runs["c"]], tmp_path / "m2")
    with pytest.raises(AggregateError, match="robot 0 is also in"):
        merge_shards([runs["a"], runs["a"], runs["b"]], tmp_path / "m3")
    assert merge_shards([runs["a"]], tmp_path / "m4", partial=True) == tmp_path / "m4"
    assert json.loads((tmp_path / "m4" / "metrics.json").read_text())["missing_robots"] == [1]
    with pytest.raises(AggregateError, match="already holds a metrics.json"):
        merge_shards([runs["a"]], tmp_path / "m4", partial=True)
    single = nnmpc.run([*REACH, "scenario.duration=1", "logger.enabled=false"], run_dir=tmp_path / "single")
    with pytest.raises(AggregateError, match="not a campaign shard's metrics"):
        merge_shards([single.run_dir], tmp_path / "m5")
    assert not any((tmp_path / f"m{i}").exists() for i in (1, 2, 3, 5))


def test_the_aggregate_command_exits_2_naming_the_problem(tmp_path, capsys):
    from nnmpc.aggregate import main

    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "nowhere")])
    assert exc.value.code == 2 and "nowhere: not a directory" in capsys.readouterr().err


def test_campaign_experiments_compose_with_their_draws():
    s2 = cfg_for("experiment=campaign_s2")
    draws = draw_scenarios(s2, range(3))
    assert {k for k in draws[0].values} == {
        "scenario.boxes.cube_a.center[0]", "scenario.boxes.cube_a.center[1]", "scenario.boxes.cube_a.center[2]",
        "scenario.spheres.sphere.motion.t0", *(f"scenario.theta0[{j}]" for j in range(4))}
    assert draws[0].scenario.name == "rectangle_dynamic" and s2.campaign.robots == 16
    s4 = cfg_for("experiment=campaign_s4", "adaptation=none", "disturbance=none", "object_predictor=const_velocity")
    ev = draw_scenarios(s4, [0])[0].scenario.mass_event
    assert 1.0 <= ev.delta < 3.0 and 15.0 <= ev.time <= 40.0 and ev.link == 4
    assert s4.adaptation._target_.endswith("FrozenOptimizer") and s4.disturbance._target_.endswith("NoDisturbance")


@pytest.mark.slow
def test_a_submitit_multirun_of_shards_merges(tmp_path):
    """Two shards launched by Hydra's submitit launcher (local executor), then merged."""
    import subprocess
    import sys

    exe = Path(sys.executable).parent
    sweep = tmp_path / "sweep"
    proc = subprocess.run([str(exe / "nnmpc-run"), "-m", "hydra/launcher=submitit_local", *REACH[:-1],
                           REACH[-1], "scenario.duration=1", "campaign.robots=2", "campaign.shards=2",
                           "campaign.shard=0,1", "logger.enabled=false", f"hydra.sweep.dir={sweep}",
                           "hydra.launcher.timeout_min=10"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    merged = subprocess.run([str(exe / "nnmpc-aggregate"), str(sweep)], capture_output=True, text=True, timeout=120)
    assert merged.returncode == 0, merged.stderr
    assert "campaign: 2 robots" in merged.stdout
    m = json.loads((sweep / "merged" / "metrics.json").read_text())
    assert [r["robot"] for r in m["robots"]] == [0, 1] and m["complete"] is True
