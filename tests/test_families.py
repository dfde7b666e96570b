"""Scenario families: distributions drawn per robot from (seed, robot, key), checked per robot."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from nnmpc.errors import ConfigError
from nnmpc.runner import CONF_DIR, prepare
from nnmpc.scenarios import Scenario, ScenarioConfigError, families
from nnmpc.sim.campaign import draw_scenarios, shard_range

NODE = {
    "_target_": "nnmpc.scenarios.Scenario", "name": "x", "duration": 10.0, "seed": 0,
    "reference": {"kind": "point", "point": [0.5, {"uniform": [0.2, 0.4]}, 0.4]},
    "theta0": [{"normal": [0.0, 0.05]}, 0.6, -1.2, 0.6],
    "spheres": {"s": {"radius": {"uniform": [0.05, 0.1]},
                      "motion": {"kind": "circle", "center": [0.5, 0.0, 0.6], "radius": 0.2,
                                 "angular_speed": {"uniform": [0.1, 0.3]}, "phase": {"uniform": [0, 6.28]}}}},
    "mass_change": {"time": {"uniform": [2.0, 4.0]}, "link": 4, "delta": {"normal": [2.0, 0.5]}},
    "faults": {"solver_fault_at": [{"uniform": [5.0, 6.0]}], "joint_noise_std": 0.0},
}
KEYS = {"scenario.reference.point[1]", "scenario.theta0[0]", "scenario.spheres.s.radius",
        "scenario.spheres.s.motion.angular_speed", "scenario.spheres.s.motion.phase", "scenario.mass_change.time",
        "scenario.mass_change.delta", "scenario.faults.solver_fault_at[0]"}


def cfg_for(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=[*overrides, "progress=false"])


def test_every_distribution_at_any_depth_is_replaced_by_a_number_in_its_range():
    node, values = families.draw(NODE, seed=3, robot=5)
    assert set(values) == KEYS
    assert not families.has_distributions(node) and families.has_distributions(NODE)
    assert node["reference"]["point"][1] == values["scenario.reference.point[1]"]
    assert 0.2 <= values["scenario.reference.point[1]"] < 0.4
    assert 0.05 <= node["spheres"]["s"]["radius"] < 0.1
    assert 2.0 <= node["mass_change"]["time"] < 4.0 and node["mass_change"]["link"] == 4
    assert 5.0 <= node["faults"]["solver_fault_at"][0] < 6.0
    scenario = instantiate({**node, "robot": 5})
    assert scenario.mass_event.time == node["mass_change"]["time"] and scenario.robot == 5


def test_a_draw_depends_on_seed_robot_and_key_only():
    a, va = families.draw(NODE, 3, 5)
    b, vb = families.draw(NODE, 3, 5)
    assert va == vb
    assert families.draw(NODE, 4, 5)[1] != va and families.draw(NODE, 3, 6)[1] != va
    other = {**NODE, "theta0": [{"normal": [0.0, 0.05]}, {"uniform": [0.5, 0.7]}, -1.2, 0.6]}
    _, vo = families.draw(other, 3, 5)  # one more distribution elsewhere: the others keep their draws
    assert {k: vo[k] for k in va} == va and "scenario.theta0[1]" in vo


def test_draws_follow_their_distributions():
    node = {"a": {"uniform": [1.0, 3.0]}, "b": {"normal": [2.0, 0.5]}}
    draws = [families.draw(node, 0, b)[1] for b in range(4000)]
    a = np.array([d["scenario.a"] for d in draws])
    b = np.array([d["scenario.b"] for d in draws])
    assert a.min() >= 1.0 and a.max() < 3.0
    assert abs(a.mean() - 2.0) < 4 * math.sqrt(4 / 12 / 4000) and abs(a.std() - math.sqrt(4 / 12)) < 0.02
    assert abs(b.mean() - 2.0) < 4 * 0.5 / math.sqrt(4000) and abs(b.std() - 0.5) < 0.02
    assert families.draw({"c": {"uniform": [2.5, 2.5]}}, 0, 0)[0]["c"] == 2.5


@pytest.mark.parametrize(("value", "message"), [
    ({"uniform": [3, 1]}, "lo <= hi"),
    ({"normal": [0, -1]}, "std >= 0"),
    ({"uniform": [1]}, "uniform: \\[lo, hi\\]"),
    ({"normal": ["a", 1]}, "finite numbers"),
])
def test_malformed_distributions_are_named(value, message):
    errors = families.check({"theta0": [value]})
    assert len(errors) == 1 and errors[0].startswith("scenario.theta0[0]=") and message.replace("\\", "") in \
        errors[0].replace("\\", "")
    with pytest.raises(ValueError):
        families.draw({"theta0": [value]}, 0, 0)


def test_run_wide_keys_cannot_be_drawn_and_a_scenario_refuses_undrawn_values():
    errors = families.check({"duration": {"uniform": [1, 2]}, "reference": {"speed": {"uniform": [1, 2]}}})
    assert errors == ["scenario.duration={'uniform': [1, 2]} is invalid: duration cannot be drawn (the same for "
                      "every robot of a campaign); allowed a number"]
    with pytest.raises(ConfigError, match="duration cannot be drawn"):
        prepare(cfg_for("scenario=reach", "scenario.duration={uniform:[1,2]}"))
    with pytest.raises(ScenarioConfigError, match=r"scenario.reference.point\[1\]=.*is a distribution"):
        Scenario(**{k: v for k, v in NODE.items() if k != "_target_"})


def test_robot_b_draws_the_same_in_any_campaign_and_shard():
    cfg = cfg_for("experiment=campaign_s4")
    small = draw_scenarios(cfg, range(3))
    large = draw_scenarios(cfg, range(12))
    alone = draw_scenarios(cfg, [2])
    assert small[2].values == large[2].values == alone[0].values
    assert small[2].scenario.mass_event == large[2].scenario.mass_event
    assert len({d.values["scenario.mass_change.delta"] for d in large}) == 12
    shards = [list(shard_range(10, i, 3)) for i in range(3)]
    assert sum(shards, []) == list(range(10)) and [len(s) for s in shards] == [3, 3, 4]


def test_drawn_event_times_move_onto_the_sample_grid():
    cfg = cfg_for("experiment=campaign_s4")
    for d in draw_scenarios(cfg, range(6)):
        t = d.scenario.mass_event.time
        assert abs(t / 0.5 - round(t / 0.5)) < 1e-9 and 15.0 <= t <= 40.0
        (key, drawn, moved), = d.snapped
        assert key == "scenario.mass_change.time" and moved == t and 0 < moved - drawn < 0.5


def test_each_robots_draw_is_validated_naming_the_robot():
    cfg = cfg_for("scenario=reach", "campaign.robots=20", "scenario.theta0=[{normal:[0,2]},0.6,-1.2,0.6]")
    with pytest.raises(ConfigError) as err:
        prepare(cfg)
    lines = str(err.value).splitlines()[1:]
    bad = [b for b, d in enumerate(draw_scenarios(cfg, range(20), check=False))
           if abs(d.scenario.theta0[0]) > 2.9671]
    assert bad and lines[0].strip().startswith(f"robot {bad[0]}: scenario.theta0[0]=")
    assert "the limits of joint1" in lines[0]
    assert len(lines) == min(len(bad), 5) + (len(bad) > 5)
    # a bad value shared by every robot is reported once, without a robot
    cfg = cfg_for("scenario=reach", "campaign.robots=4", "scenario.theta0=[{uniform:[0,0.1]},0.6,-1.2,0.6]",
                  "+scenario.capture_radius=-1")
    with pytest.raises(ConfigError) as err:
        prepare(cfg)
    assert str(err.value).splitlines()[1:] == ["  scenario.capture_radius=-1 is invalid: allowed > 0 m"]
    # a single run names no robot
    with pytest.raises(ConfigError, match=r"^invalid config:\n  scenario.theta0\[0\]=") as err:
        prepare(cfg_for("scenario=reach", "scenario.theta0=[{uniform:[3,4]},0.6,-1.2,0.6]"))
    assert "robot" not in str(err.value).split("rad")[0]


def test_campaign_keys_are_validated():
    with pytest.raises(ConfigError) as err:
        prepare(cfg_for("scenario=reach", "campaign.robots=4", "campaign.shards=2", "campaign.shard=2",
                        "campaign.record=-1"))
    text = str(err.value)
    assert "campaign.shard=2 is invalid: allowed an integer in 0..1 (campaign.shards=2)" in text
    assert "campaign.record=-1 is invalid" in text
    with pytest.raises(ConfigError, match="campaign.shards=5 is invalid: allowed at most campaign.robots=4"):
        prepare(cfg_for("scenario=reach", "campaign.robots=4", "campaign.shards=5"))
    with pytest.raises(ConfigError, match="campaign.device='tpu' is invalid"):
        prepare(cfg_for("scenario=reach", "campaign.device=tpu"))


def test_cuda_is_refused_where_there_is_none(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match=r"campaign.device='cuda' is invalid: allowed cpu \(no CUDA device here\)"):
        prepare(cfg_for("scenario=reach", "campaign.device=cuda"))


def test_a_reference_offset_places_the_whole_path():
    offset = "+scenario.reference.offset=[0.0,{uniform:[-0.05,0.05]},0.02]"
    base = cfg_for("scenario=rectangle_static").scenario
    moved = cfg_for("scenario=rectangle_static", offset).scenario
    a = draw_scenarios(cfg_for("scenario=rectangle_static"), [0])[0].scenario
    d = draw_scenarios(cfg_for("scenario=rectangle_static", offset), [0])[0]
    dy = d.values["scenario.reference.offset[1]"]
    t = np.linspace(0.0, 100.0, 50)
    assert np.allclose(d.scenario.reference_at(t) - a.reference_at(t), [0.0, dy, 0.02], atol=1e-12)
    assert base.reference.corners == moved.reference.corners  # the config's corners are left as written
    with pytest.raises(ConfigError, match=r"scenario.reference.offset=\[1, 2\] is invalid"):
        draw_scenarios(cfg_for("scenario=reach", "+scenario.reference.offset=[1,2]"), [0])
