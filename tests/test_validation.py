"""Config validation: every bad value fails before anything runs, naming key, value and range."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir

from nnmpc.runner import CONF_DIR, run
from nnmpc.validation import ConfigError, validate_config


def cfg_for(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=list(overrides))


BAD = [
    ("sample_time=0", "sample_time", "0", "> 0 s"),
    ("sample_time=-1", "sample_time", "-1", "> 0 s"),
    ("mpc.horizon=0", "mpc.horizon", "0", ">= 1"),
    ("mpc.control_horizon=7", "mpc.control_horizon", "7", "N_C <= N_P"),
    ("mpc.control_horizon=0", "mpc.control_horizon", "0", "1 <= N_C"),
    ("plant.substeps=0", "plant.substeps", "0", ">= 1"),
    ("torch_threads=0", "torch_threads", "0", ">= 1"),
    ("robot.actuator.v_max=0", "robot.actuator.v_max", "0", "> 0 V"),
    ("robot.link_radius=-0.1", "robot.link_radius", "-0.1", ">= 0 m"),
    ("robot.actuator.gear_ratios=[0.01,0,0.1,0.1]", "robot.actuator.gear_ratios", "0", "non-zero"),
    ("robot.actuator.R_a=-6.5", "robot.actuator.R_a", "-6.5", "> 0 ohm"),
    ("robot.link_masses=[1,-0.5,0.4,0.3]", "robot.link_masses", "-0.5", "> 0 kg"),
    ("robot.friction.smoothing=0", "robot.friction.smoothing", "0", "> 0"),
    ("cost.terms.tracking.weight=-1", "cost.terms.tracking.weight", "-1", ">= 0"),
    ("cost.terms.obstacle.weight=-0.9", "cost.terms.obstacle.weight", "-0.9", ">= 0"),
    ("cost.terms.tracking.d_max=0", "cost.terms.tracking.d_max", "0", "> cost.terms.tracking.d_min"),
    ("cost.terms.obstacle.d_max=-1", "cost.terms.obstacle.d_max", "-1", "> cost.terms.obstacle.d_min"),
    ("cost.terms.clearance.d_safe=-0.05", "cost.terms.clearance.d_safe", "-0.05", ">= 0 m"),
    ("adaptation.lam=1.0", "adaptation.lam", "1.0", "0 < lambda < 1"),
    ("adaptation.lam=0", "adaptation.lam", "0", "0 < lambda < 1"),
    ("adaptation.eta=0", "adaptation.eta", "0", "> 0"),
    ("adaptation=sgd adaptation.lr=-0.1", "adaptation.lr", "-0.1", "> 0"),
    ("object_predictor.window=2", "object_predictor.window", "2", ">= 3"),
    ("solver.max_iter=-1", "solver.max_iter", "-1", ">= 0"),
    ("solver.multi_start=0", "solver.multi_start", "0", ">= 1"),
    ("scenario.duration=0", "scenario.duration", "0", "> 0 s"),
    ("scenario.boxes.cube_a.side=0", "scenario.boxes.cube_a.side", "0", "> 0 m"),
    ("scenario.spheres.sphere.radius=-0.1", "scenario.spheres.sphere.radius", "-0.1", "> 0 m"),
    ("scenario=mass_change scenario.mass_change.time=200", "scenario.mass_change.time", "200", "[0, scenario"),
    ("scenario=mass_change scenario.mass_change.link=7", "scenario.mass_change.link", "7", "1..4"),
    ("scenario.reference.speed=0", "scenario.reference.speed", "0", "> 0 m/s"),
    ("+scenario.faults.joint_noise_std=-0.01", "scenario.faults.joint_noise_std", "-0.01", ">= 0 rad"),
    ("+scenario.faults.joint_dropout=[[120,130]]", "scenario.faults.joint_dropout[0]", "[120, 130]", "start <"),
    ("+scenario.faults.motor_gain_loss={time:5,joint:9}", "scenario.faults.motor_gain_loss.joint", "9", "1..4"),
    ("+scenario.spheres.sphere.appear_at=500", "scenario.spheres.sphere.appear_at", "500", "[0, scenario"),
    ("scenario.theta0=[0,0.6]", "scenario.theta0", "[0, 0.6]", "4 finite angles"),
]


@pytest.mark.parametrize(("override", "key", "value", "allowed"), BAD, ids=[b[0] for b in BAD])
def test_bad_value_names_key_value_and_range(override, key, value, allowed):
    cfg = cfg_for(*override.split(" "))
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    lines = [ln.strip() for ln in str(info.value).splitlines()[1:]]
    assert len(lines) == 1, lines  # one message per bad key, and only the bad key
    assert lines[0].startswith(f"{key}=") and value in lines[0] and allowed in lines[0], lines[0]


def test_at_least_twenty_distinct_keys_are_covered():
    assert len({b[1] for b in BAD}) >= 20


def test_several_bad_keys_give_one_line_each():
    cfg = cfg_for("sample_time=0", "cost.terms.tracking.weight=-1", "adaptation.eta=0")
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    keys = [ln.strip().split("=")[0] for ln in str(info.value).splitlines()[1:]]
    assert keys == ["sample_time", "cost.terms.tracking.weight", "adaptation.eta"]


def test_the_default_config_and_every_experiment_are_valid():
    validate_config(cfg_for())
    for exp in ("paper_fig6", "paper_fig15", "paper_fig22", "paper_fig28"):
        validate_config(cfg_for(f"experiment={exp}"))


def test_run_refuses_before_writing_anything(tmp_path):
    with pytest.raises(ConfigError, match="cost.terms.tracking.weight"):
        run(cfg_for("cost.terms.tracking.weight=-1", f"run_dir={tmp_path}"))
    assert list(tmp_path.iterdir()) == []
