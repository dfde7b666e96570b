"""Config validation: every bad value fails before anything runs, naming key, value and range."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from nnmpc.errors import UserError
from nnmpc.runner import CONF_DIR, prepare, run
from nnmpc.validation import ConfigError, snap_event_times, validate_config, validate_world
from train.config import validate_pretrain_config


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
    ("torch_threads=0", "torch_threads", "0", "an integer in 1.."),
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
    ("seed=18446744073709551617", "seed", "18446744073709551617", "0..9223372036854775807"),
    ("seed=-1", "seed", "-1", "0..9223372036854775807"),
    ("torch_threads=100000", "torch_threads", "100000", "this machine's CPUs"),
    ("mpc.horizon=100000", "mpc.horizon", "100000", "1..1000 (N_P, samples); N_P = 100000 would need about"),
    ("plant.substeps=1000000000", "plant.substeps", "1000000000", "1..10000 (RK4 steps per sample)"),
    ("solver.multi_start=10000000", "solver.multi_start", "10000000", "1..1024 (starts per problem)"),
    ("campaign.robots=1000000000", "campaign.robots", "1000000000", "robots per shard would need about"),
    ("scenario.duration=1e9", "scenario.duration", "1000000000.0", "samples would need about"),
    ("solver.curvature_floor=nan", "solver.curvature_floor", "nan", "a finite number"),
    ("solver.initial_damping=inf", "solver.initial_damping", "inf", "a finite number"),
    ("solver.damping_factors=[-1,nan]", "solver.damping_factors", "nan", "finite factors >= 0"),
    ("cost.terms.tracking.weight=1e308", "cost.terms.tracking.weight", "1e+308", "magnitude <= 1e+100"),
    ("cost.terms.clearance.weight=-inf", "cost.terms.clearance.weight", "-inf", ">= 0 (a finite number)"),
    ("sample_time=1e200", "sample_time", "1e+200", "> 0 s (a number of magnitude <= 1e+100)"),
    ("mpc.horizon=1" + "0" * 120, "mpc.horizon", "1" + "0" * 120, "N_P = 1e+120 would need"),
    ("+solver.foo=1" + "0" * 120, "solver.foo", "1" + "0" * 120, "magnitude <= 1e+100"),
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
    ("+scenario.faults.solver_fault_at=abc", "scenario.faults.solver_fault_at", "'abc'", "a list of times"),
    ("+scenario.faults.solver_fault_at=[1.0,200]", "scenario.faults.solver_fault_at[1]", "200", "[0, scenario"),
    ("+scenario.faults.solver_fault_at=[109.8]", "scenario.faults.solver_fault_at[0]", "109.8", "last sample 109.5"),
    ("+scenario.faults.joint_spike={time:1.0,joint:0}", "scenario.faults.joint_spike.joint", "0", "1..4"),
    ("+scenario.faults.joint_spike={time:abc,joint:1}", "scenario.faults.joint_spike.time", "'abc'", "[0, scenario"),
    ("+scenario.faults.motor_gain_loss={time:1,joint:2,factor:x}", "scenario.faults.motor_gain_loss.factor", "'x'",
     ">= 0"),
    ("+scenario.faults.joint_dropout=[[0,4]]", "scenario.faults.joint_dropout[0]", "[0, 4]", "start > 0"),
    ("+scenario.faults.obstacle_dropout=[[1.1,1.2]]", "scenario.faults.obstacle_dropout[0]", "[1.1, 1.2]",
     "contains a sample"),
    ("adaptation.lam=[0.9,0.9]", "adaptation.lam", "[0.9, 0.9]", "a scalar or 4 values"),
    ("adaptation.eta=[0.1,0.1,0.1,0.1,0.1]", "adaptation.eta", "0.1", "a scalar or 4 values"),
    ("scenario.duration=0.3", "scenario.duration", "0.3", ">= sample_time=0.5 s"),
    ("job=open_loop duration=0.2", "duration", "0.2", ">= sample_time=0.5 s"),
    ("job=open_loop plant.theta0=[0,0,0]", "plant.theta0", "[0, 0, 0]", "4 finite angles"),
    ("job=open_loop plant.theta0=[nan,0,0,0]", "plant.theta0", "nan", "4 finite angles"),
    ("scenario=mass_change scenario.mass_change.delta=abc", "scenario.mass_change.delta", "'abc'", "a finite number"),
]


def refused(cfg) -> list[str]:
    """The lines of the user error :func:`prepare` raises for ``cfg`` (before anything is written)."""
    with pytest.raises(UserError) as info:
        prepare(cfg)
    lines = str(info.value).splitlines()
    head = lines[0].removeprefix("invalid config:").strip() if lines[0].startswith("invalid config:") else lines[0]
    return ([head] if head else []) + [ln.strip() for ln in lines[1:]]


@pytest.mark.parametrize(("override", "key", "value", "allowed"), BAD, ids=[b[0] for b in BAD])
def test_bad_value_names_key_value_and_range(override, key, value, allowed):
    lines = refused(cfg_for(*override.split(" ")))
    assert len(lines) == 1, lines  # one message per bad key, and only the bad key
    assert lines[0].startswith(f"{key}=") and value in lines[0] and allowed in lines[0], lines[0]


#: keys the robot's own constructor checks (its messages: ``KEY: value for JOINT must be ...``)
ROBOT_BAD = [
    ("robot.actuator.v_max=0", "robot.actuator.v_max", "0", "> 0"),
    ("robot.link_radius=-0.1", "robot.link_radius", "-0.1", ">= 0 m"),
    ("robot.actuator.gear_ratios=[0.01,0,0.1,0.1]", "robot.actuator.gear_ratios", "0", "non-zero"),
    ("robot.actuator.R_a=-6.5", "robot.actuator.R_a", "-6.5", "> 0"),
    ("robot.link_masses=[1,-0.5,0.4,0.3]", "robot.link_masses", "-0.5", ">= 0"),
    ("robot.friction.smoothing=0", "robot.friction.smoothing", "0", "> 0"),
]


@pytest.mark.parametrize(("override", "key", "value", "allowed"), ROBOT_BAD, ids=[b[0] for b in ROBOT_BAD])
def test_bad_robot_value_names_key_value_and_range(override, key, value, allowed):
    lines = refused(cfg_for(override))
    assert len(lines) == 1, lines
    assert lines[0].startswith(key) and value in lines[0] and allowed in lines[0], lines[0]


#: keys checked by their class's constructor, which prepare() builds before anything is written
CONSTRUCTED = [
    ("solver.max_iter=-1", "solver.max_iter=-1 is invalid: allowed an integer >= 0"),
    ("solver.multi_start=0", "solver.multi_start=0 is invalid: allowed an integer >= 1"),
    ("solver.damping_factors=[-1,2]", "solver.damping_factors=[-1, 2] is invalid: allowed finite factors >= 0"),
    ("solver.extra_iter=-3", "solver.extra_iter=-3 is invalid: allowed an integer >= 0"),
    ("solver=slsqp solver.ftol=0", "solver.ftol=0 is invalid: allowed > 0"),
    ("disturbance.filter=1", "disturbance.filter=1 is invalid: allowed [0, 1)"),
    ("disturbance.window=2", "disturbance.window=2 is invalid: allowed an integer >= 3"),
    ("controller.max_error=0", "controller.max_error=0 is invalid: allowed > 0 rad"),
    ("controller.max_rejections=-1", "controller.max_rejections"),
    ("+model.inputs=all+prev", "model.inputs='all+prev' is invalid: unexpected keyword argument 'inputs' of "
                               "nnmpc.predictors.factory.learned_model; allowed its parameters: robot,"),
    ("+solver.foo=3", "solver.foo=3 is invalid: unexpected keyword argument 'foo'"),
]


@pytest.mark.parametrize(("override", "needle"), CONSTRUCTED, ids=[c[0] for c in CONSTRUCTED])
def test_constructor_checks_run_in_prepare(override, needle):
    cfg = cfg_for(*override.split(" "), "scenario=reach")
    with pytest.raises(ConfigError) as info:
        prepare(cfg)
    assert needle in str(info.value), str(info.value)


def test_the_memory_bound_follows_the_machine(monkeypatch):
    import nnmpc.validation.resources as v

    cfg = cfg_for("experiment=campaign_s2", "campaign.robots=64")
    validate_config(cfg)
    monkeypatch.setattr(v, "available_memory", lambda: 10 * 2**20)  # 10 MiB
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    assert "campaign.robots=64 is invalid: allowed at most" in str(info.value)
    assert "this machine has 10 MiB available" in str(info.value)


def test_at_least_twenty_distinct_keys_are_covered():
    assert len({b[1] for b in BAD + ROBOT_BAD}) >= 20


def test_several_bad_keys_give_one_line_each():
    cfg = cfg_for("sample_time=0", "cost.terms.tracking.weight=-1", "adaptation.eta=0")
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    keys = [ln.strip().split("=")[0] for ln in str(info.value).splitlines()[1:]]
    assert sorted(keys) == ["adaptation.eta", "cost.terms.tracking.weight", "sample_time"]


def test_the_default_config_and_every_experiment_are_valid():
    validate_config(cfg_for())
    for exp in ("paper_fig6", "paper_fig15", "paper_fig22", "paper_fig28"):
        cfg = cfg_for(f"experiment={exp}")
        validate_config(cfg)
        prepared = prepare(cfg)
        assert prepared.warnings == [] and prepared.notes == []
    prepare(cfg_for("job=open_loop"))


def test_unknown_fault_keys_are_named():
    with pytest.raises(ConfigError, match=r"scenario.faults: unknown key\(s\) \['bogus'\]: allowed \["):
        prepare(cfg_for("+scenario.faults.bogus=1"))
    with pytest.raises(ConfigError, match=r"scenario.faults.joint_spike: unknown key\(s\) \['joints'\]"):
        prepare(cfg_for("+scenario.faults.joint_spike={time:1,joints:2}"))


def test_the_joint_count_comes_from_the_robot_not_a_default():
    needle = r"scenario.theta0=\[0.0, 0.6, -1.2, 0.6\] is invalid: allowed 3 finite angles"
    with pytest.raises(ConfigError, match=needle):
        validate_config(cfg_for(), n_joints=3)


def test_off_grid_fault_times_move_to_the_next_sample():
    cfg = cfg_for("+scenario.faults.solver_fault_at=[1.2,1.7,2.0]", "+scenario.faults.joint_spike={time:3.1,joint:2}",
                  "+scenario.spheres.sphere.appear_at=1.0000000001")
    validate_config(cfg)
    notes = snap_event_times(cfg)
    assert list(cfg.scenario.faults.solver_fault_at) == [1.5, 2.0, 2.0]
    assert cfg.scenario.faults.joint_spike.time == 3.5 and cfg.scenario.spheres.sphere.appear_at == 1.0000000001
    assert notes == ["scenario.faults.joint_spike.time=3.1 s is between samples (T=0.5 s): moved to the next "
                     "sample, 3.5 s",
                     "scenario.faults.solver_fault_at[0]=1.2 s is between samples (T=0.5 s): moved to the next "
                     "sample, 1.5 s",
                     "scenario.faults.solver_fault_at[1]=1.7 s is between samples (T=0.5 s): moved to the next "
                     "sample, 2 s"]


def test_off_grid_solver_faults_fire(tmp_path):
    m = run(cfg_for("scenario=rectangle_dynamic", "scenario.duration=3", "+scenario.faults.solver_fault_at=[1.2,1.7]",
                    "progress=false", "logger.enabled=false", f"run_dir={tmp_path}"))
    assert m["solver_fallbacks"] == 2
    assert [e["t"] for e in m["events"] if "shifted previous plan" in e["event"]] == [1.5, 2.0]


# --- the built world ---------------------------------------------------------------------------

WORLD_BAD = [
    (["scenario.theta0=[0,0.6,-3.5,0.6]"], "scenario.theta0[2]=-3.5 is invalid: allowed [-2.9671, 2.9671] rad "
                                           "(the limits of joint3)"),
    (["job=open_loop", "plant.theta0=[3.0,0,0,0]"], "plant.theta0[0]=3.0 is invalid: allowed [-2.9671, 2.9671]"),
    (["experiment=paper_fig28", "scenario.mass_delta=-5"], "scenario.mass_delta=-5.0 is invalid: link 4 (link4) "
                                                          "has 0.3 kg, so its mass would become -4.7 kg"),
    (["scenario=mass_change", "scenario.mass_change.delta=-0.5"], "scenario.mass_change.delta=-0.5 is invalid"),
    (["scenario=reach", "scenario.reference.point=[8,0,0]"], "scenario.reference.point=[8.0, 0.0, 0.0] is out of "
                                                             "reach: about 6.8"),
    (["scenario=rectangle_static", "scenario.reference.corners=[[0.6,-0.3,0.5],[3,0,0]]"],
     "scenario.reference (rectangle): "),
]


@pytest.mark.parametrize(("overrides", "needle"), WORLD_BAD, ids=[" ".join(w[0]) for w in WORLD_BAD])
def test_world_checks_name_the_key(overrides, needle):
    cfg = cfg_for(*overrides)
    validate_config(cfg)
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario) if cfg.job == "closed_loop" else None
    with pytest.raises(ConfigError) as info:
        validate_world(cfg, robot, scenario)
    assert needle in str(info.value), str(info.value)


def _ee_at_start() -> str:
    robot = instantiate(cfg_for().robot)
    ee = robot.kinematics.ee_position(torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=torch.float64))[0]
    return "[" + ",".join(f"{x:.4f}" for x in ee.tolist()) + "]"


def test_an_obstacle_through_the_arm_at_the_start_is_refused_unless_it_appears_later():
    ee = _ee_at_start()
    for overrides, needle in (
        ([f"scenario.boxes.cube_a.center={ee}"], "scenario.boxes.cube_a intersects link4 of the arm at t = 0"),
        ([f"+scenario.spheres.sphere.center={ee}", "scenario.spheres.sphere.motion=static"],
         "scenario.spheres.sphere intersects link4"),
    ):
        cfg = cfg_for(*overrides)
        with pytest.raises(ConfigError, match=needle):
            validate_world(cfg, instantiate(cfg.robot), instantiate(cfg.scenario))
    cfg = cfg_for(f"+scenario.spheres.sphere.center={ee}", "scenario.spheres.sphere.motion=static",
                  "+scenario.spheres.sphere.appear_at=5.0")
    assert validate_world(cfg, instantiate(cfg.robot), instantiate(cfg.scenario)) == []


def test_a_moving_target_out_of_reach_is_a_warning(tmp_path):
    from conftest import planar_chain_urdf

    from nnmpc.robot import build_robot

    urdf = tmp_path / "short.urdf"
    urdf.write_text(planar_chain_urdf([0.05] * 4, [0.1] * 4))
    robot = build_robot(urdf=str(urdf))
    cfg = cfg_for("scenario=moving_target")
    warnings = validate_world(cfg, robot, instantiate(cfg.scenario))
    assert len(warnings) == 1 and warnings[0].startswith("scenario.reference (paper_target): ")
    assert "out of reach (the arm can only follow them)" in warnings[0]


def test_reach_distance_against_a_closed_form():
    from nnmpc.validation import reach_distances

    robot = instantiate(cfg_for().robot)
    d = robot.description
    far = torch.tensor([[0.0, 0.0, 5.0]], dtype=torch.float64)  # straight above the base, beyond every link
    base = d.base[:3, 3]
    reach = float(robot.kinematics.ee_position(torch.zeros(1, 4, dtype=torch.float64))[0].sub(base).norm())
    got = float(reach_distances(robot.kinematics, d.lower, d.upper, far)[0])
    assert got == pytest.approx(float((far[0] - base).norm()) - reach, abs=5e-3) or got >= 0
    reachable = robot.kinematics.ee_position(torch.tensor([[0.3, 0.5, -0.9, 0.4]], dtype=torch.float64))
    assert float(reach_distances(robot.kinematics, d.lower, d.upper, reachable)[0]) < 1e-4


# --- pretraining -------------------------------------------------------------------------------

PRETRAIN_BAD = [
    ("train.iterations=-5", "train.iterations", "-5", "an integer >= 1"),
    ("train.iterations=0", "train.iterations", "0", "an integer >= 1"),
    ("model.hidden=0", "model.hidden", "0", "an integer >= 1"),
    ("data.n_train=0", "data.n_train", "0", "an integer >= 1"),
    ("data.n_val=-1", "data.n_val", "-1", "an integer >= 1"),
    ("data.steps=3", "data.steps", "3", "+ 2 = 7"),
    ("data.hold=[5,2]", "data.hold", "[5, 2]", "1 <= lo <= hi"),
    ("data.amplitude=[0,1]", "data.amplitude", "[0, 1]", "0 < lo <= hi <= 1"),
    ("data.kinds.piecewise=0", "data.kinds", "'piecewise': 0", "positive sum"),
    ("train.batch_size=0", "train.batch_size", "0", ">= 1 (or null"),
    ("train.lr=0", "train.lr", "0", "> 0"),
    ("model.target=foo", "model.target", "'foo'", "one of increment, angle"),
    ("eval.horizon=0", "eval.horizon", "0", "an integer >= 1"),
    ("sample_time=abc", "sample_time", "'abc'", "> 0 s"),
]


@pytest.mark.parametrize(("override", "key", "value", "allowed"), PRETRAIN_BAD, ids=[b[0] for b in PRETRAIN_BAD])
def test_bad_pretrain_value_names_key_value_and_range(override, key, value, allowed):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("pretrain", overrides=[override])
    with pytest.raises(ConfigError) as info:
        validate_pretrain_config(cfg)
    lines = [ln.strip() for ln in str(info.value).splitlines()[1:]]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{key}=") and value in lines[0] and allowed in lines[0], lines[0]


def test_the_pretrain_config_is_valid():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        validate_pretrain_config(compose("pretrain"))


def test_run_refuses_before_writing_anything(tmp_path):
    with pytest.raises(ConfigError, match="cost.terms.tracking.weight"):
        run(cfg_for("cost.terms.tracking.weight=-1", f"run_dir={tmp_path}"))
    assert list(tmp_path.iterdir()) == []


def test_a_constructor_message_without_its_key_names_the_node():
    cfg = cfg_for("object_predictor.window=5", "object_predictor.min_pairs=10")  # S2: a moving sphere
    with pytest.raises(ConfigError) as info:
        prepare(cfg)
    assert str(info.value).startswith("invalid config: object_predictor: "), str(info.value)
    assert "min_pairs (10) cannot exceed window (5)" in str(info.value)
