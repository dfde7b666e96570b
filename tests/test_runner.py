"""The Hydra runner and the closed loop: composition, short scenario runs, recording, report."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate

from nnmpc.controller import NeuroPredictiveController
from nnmpc.robot import ActuatedArm, Plant
from nnmpc.runner import CONF_DIR, ConfigError, run
from nnmpc.sim.build import build_controller

ROOT = Path(CONF_DIR).parent
GROUPS = {
    "scenario": ["reach", "rectangle_static", "rectangle_dynamic", "moving_target", "mass_change",
                 *(f"{arm}_{name}" for arm in ("panda", "ur5") for name in ("path", "dynamic", "target")),
                 "panda_reach", "ur5_reach", "panda_family", "ur5_family"],
    "model": ["learned", "hybrid", "oracle"],
    "adaptation": ["lyapunov", "lyapunov_residual", "sgd", "adam", "none"],
    "disturbance": ["input", "input_posterior", "residual", "none"],
    "guard": ["none", "model_error"],
    "object_predictor": ["nn", "const_velocity", "const_accel"],
    "solver": ["pgn", "pgn_compiled", "pnewton", "pnewton_compiled", "newton", "bfgs", "lbfgs", "adam", "slsqp",
               "casadi", "mppi", "pgn_codegen"],
    "profile": ["steps", "random"],
}
EXPERIMENTS = ["paper_fig6", "paper_fig15", "paper_fig22", "paper_fig28"]


def cfg_for(*overrides: str, run_dir: Path | None = None):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        extra = [f"run_dir={run_dir}"] if run_dir is not None else []
        return compose("config", overrides=[*overrides, "progress=false", *extra])


def test_group_files_exist_for_every_option():
    for group, options in GROUPS.items():
        assert sorted(p.stem for p in (ROOT / "conf" / group).glob("*.yaml")) == sorted(options)


@pytest.mark.parametrize(("group", "option"), [(g, o) for g, opts in GROUPS.items() for o in opts])
def test_every_group_option_composes_and_instantiates(group, option):
    arm = option.split("_")[0] if group == "scenario" and option.startswith(("panda_", "ur5_")) else None
    cfg = cfg_for(f"{group}={option}", "scenario.duration=2" if group != "scenario" else "seed=0",
                  *([f"robot={arm}"] if arm else []))
    robot = instantiate(cfg.robot)
    assert isinstance(robot, ActuatedArm)
    if group in ("scenario", "model", "adaptation", "object_predictor", "solver", "disturbance", "guard"):
        from nnmpc.scenarios import families

        node = cfg.scenario
        if families.has_distributions(families.plain(node)):  # a family: robot 0's draw, as the runner does
            node, _ = families.draw(node, int(cfg.seed), 0)
        scenario = instantiate(node)
        plant = Plant(robot, sample_time=cfg.sample_time)
        controller = build_controller(cfg, robot, [scenario], plant)
        assert isinstance(controller, NeuroPredictiveController)
    else:
        from nnmpc.scenarios.profiles import build_profile

        profile = build_profile(cfg.profile, robot)
        u = profile(0.0)
        assert u.shape == (4,) and bool((abs(u) <= robot.u_max.numpy()).all())


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiments_are_deltas_that_compose(experiment):
    text = (ROOT / "conf" / "experiment" / f"{experiment}.yaml").read_text()
    assert text.startswith("# @package _global_")
    cfg = cfg_for(f"experiment={experiment}")
    expected = {"paper_fig6": "rectangle_static", "paper_fig15": "rectangle_dynamic",
                "paper_fig22": "moving_target", "paper_fig28": "mass_change"}[experiment]
    assert cfg.scenario.name == expected


def _run(tmp_path, *overrides):
    cfg = cfg_for(*overrides, run_dir=tmp_path)
    metrics = run(cfg)
    assert json.loads((tmp_path / "metrics.json").read_text())["samples"] == metrics["samples"]
    return metrics


def test_s0_reaches_its_target(tmp_path):
    m = _run(tmp_path, "scenario=reach")
    ts = np.load(tmp_path / "timeseries.npz")
    assert ts["tracking_error"][0] > 0.5  # it starts far away ...
    assert ts["tracking_error"][-4:].max() < 0.02  # ... and ends within 2 cm
    assert m["samples"] == 40 and m["collisions"] == 0
    assert all(np.isfinite(ts["u"]).ravel()) and np.abs(ts["u"]).max() <= 24.0


@pytest.mark.parametrize(("scenario", "extra"), [
    ("rectangle_static", []),
    ("rectangle_dynamic", []),
    ("moving_target", []),
    ("mass_change", ["scenario.mass_change.time=11.0"]),
])
def test_short_scenarios_run_with_finite_metrics_in_range(tmp_path, scenario, extra):
    m = _run(tmp_path, f"scenario={scenario}", "scenario.duration=13", *extra)
    assert m["samples"] == 26
    assert 0 <= m["tracking_rmse_m"] < 0.5
    assert np.isfinite(m["min_clearance_m"]) and m["min_clearance_m"] > 0
    assert 0 <= m["input_saturation_share"] <= 1
    assert m["solve_time_ms"]["median"] > 0 and m["solver_fallbacks"] == 0
    if scenario == "mass_change":
        assert any("mass changed" in e["event"] for e in m["events"])
        ts = np.load(tmp_path / "timeseries.npz")
        assert ts["link_mass"][-1, 3] == pytest.approx(2.3) and ts["link_mass"][0, 3] == pytest.approx(0.3)
    if scenario == "moving_target":
        assert "capture_time_s" in m


def test_recording_has_the_expected_entities_and_rows(tmp_path):
    from rerun.chunk import RrdReader

    _run(tmp_path, "scenario=rectangle_dynamic", "scenario.duration=3")
    rrd = tmp_path / "run.rrd"
    rows: dict[str, int] = {}
    static: set[str] = set()
    for chunk in RrdReader(rrd).stream():
        path = str(chunk.entity_path)
        if chunk.is_static:  # series names/colours are static rows on the series' own entity
            static.add(path)
            continue
        rows[path] = rows.get(path, 0) + chunk.num_rows
    for entity in ["/world/robot/links", "/world/robot/ee", "/world/desired/point", "/world/obstacles/sphere",
                   "/world/prediction/ee", "/world/prediction/sphere", "/plots/tracking/D_P",
                   "/plots/voltage/u", "/plots/solver/solve_ms", "/plots/lyapunov/V_star"]:
        assert rows.get(entity) == 6, (entity, rows.get(entity))
    assert {"/world/desired/path", "/world/obstacles/cube_a"} <= static
    verify = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_open_loop_job(tmp_path):
    m = _run(tmp_path, "job=open_loop", "duration=5")
    assert m["samples"] == 10 and len(m["final_theta_rad"]) == 4
    assert (tmp_path / "run.rrd").stat().st_size > 0


@pytest.mark.parametrize(("override", "key"), [
    ("mpc.control_horizon=6", "mpc.control_horizon"),
    ("sample_time=0", "sample_time"),
    ("sample_time=-0.5", "sample_time"),
    ("mpc.horizon=0", "mpc.horizon"),
    ("plant.substeps=0", "plant.substeps"),
    ("torch_threads=0", "torch_threads"),
    ("job=dance", "job"),
])
def test_bad_overrides_fail_before_the_loop_naming_the_key(tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        run(cfg_for(override, run_dir=tmp_path))
    assert not (tmp_path / "run.rrd").exists()


def test_unknown_scenario_is_a_composition_error_naming_the_group():
    with pytest.raises(ConfigCompositionException, match="scenario"):
        cfg_for("scenario=moon_landing")


def _reachable(root, depth: int = 8):
    """Every object reachable from ``root`` through attributes and containers (bounded)."""
    seen: dict[int, object] = {}
    frontier = [root]
    for _ in range(depth):
        nxt = []
        for obj in frontier:
            if id(obj) in seen or isinstance(obj, (str, bytes, int, float, type, torch.Tensor)):
                continue
            seen[id(obj)] = obj
            nxt.extend(gc.get_referents(obj))
        frontier = nxt
    return seen.values()


def test_controller_cannot_reach_the_plant_or_its_parameters():
    cfg = cfg_for("scenario=rectangle_dynamic")
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario)
    plant = Plant(robot, sample_time=cfg.sample_time)
    controller = build_controller(cfg, robot, [scenario], plant)
    kinds = {type(o) for o in _reachable(controller)}
    assert Plant not in kinds and ActuatedArm not in kinds
    # the oracle ablation, by design, does reach the plant: the walk above would find it
    oracle = build_controller(cfg_for("scenario=rectangle_dynamic", "model=oracle"), robot, [scenario], plant)
    assert Plant in {type(o) for o in _reachable(oracle)}


@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_multirun_writes_one_run_directory_per_job(tmp_path, launcher):
    exe = Path(sys.executable).parent / "nnmpc-run"
    cmd = [str(exe), "-m", f"hydra/launcher={launcher}", "scenario=reach", "scenario.duration=1,1.5",
           f"hydra.sweep.dir={tmp_path}", "progress=false", "logger.enabled=false"]
    if launcher == "joblib":
        cmd.append("hydra.launcher.n_jobs=2")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    samples = sorted(json.loads((tmp_path / d / "metrics.json").read_text())["samples"] for d in ("0", "1"))
    assert samples == [2, 3]


def test_open_loop_writes_its_time_series(tmp_path):
    m = _run(tmp_path, "job=open_loop", "duration=2", "logger.enabled=false")
    ts = np.load(tmp_path / "timeseries.npz")
    assert m["complete"] is True and ts["theta"].shape == (4, 4) and ts["u"].shape == (4, 4)
    assert np.array_equal(ts["t"], [0.0, 0.5, 1.0, 1.5])
    assert np.allclose(ts["theta"][0], [0.0, 0.6, -1.2, 0.6]) and np.array_equal(ts["u"][0], [12, 6, -4, 3])


def test_a_failing_recording_is_reported_after_the_results_are_safe(tmp_path, monkeypatch):
    from nnmpc.errors import RecordingError
    from nnmpc.viz.rerun_logger import RerunLogger

    close = RerunLogger.close

    def fail(self) -> None:
        close(self)
        raise ConnectionError("the viewer went away")

    monkeypatch.setattr(RerunLogger, "close", fail)
    with pytest.raises(RecordingError, match="the viewer went away; metrics.json and timeseries.npz are complete"):
        run(cfg_for("job=open_loop", "duration=1", run_dir=tmp_path))
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is True and "ConnectionError" in m["recording_error"]
    assert np.load(tmp_path / "timeseries.npz")["theta"].shape == (2, 4)


@pytest.mark.parametrize("arm", ["panda", "ur5"])
def test_random_open_loop_profile_fits_any_arm(arm, tmp_path):
    """profile=random drives every joint of the robot within its own u_max (N m here, not 24 V)."""
    cfg = cfg_for("job=open_loop", "profile=random", f"robot={arm}", "duration=1", "logger.enabled=false",
                  run_dir=tmp_path)
    metrics = run(cfg)
    robot = instantiate(cfg.robot)
    u = np.load(tmp_path / "timeseries.npz")["u"]
    assert metrics["samples"] == 10 and u.shape == (10, robot.n_joints)
    assert bool((np.abs(u) <= robot.u_max.numpy()).all()) and float(np.abs(u).max()) > 24.0  # torques, N m
    with pytest.raises(ConfigError, match="profile: gives 4 inputs, the robot has 7 joints"):
        run(cfg_for("job=open_loop", "profile=steps", "robot=panda", "duration=1", run_dir=tmp_path / "steps"))
