"""Scene families of the arms (nnmpc/scenarios/scene_family.py, experiment=panda_family / ur5_family):
each robot's draw depends on (seed, robot) alone, its rectangle is within reach, its obstacles lie
on its obstacle-free motion and off the tool path, and bad family values are refused naming the key."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.errors import ConfigError
from nnmpc.geometry import link_obstacle_distances
from nnmpc.robot import build_robot
from nnmpc.runner import CONF_DIR
from nnmpc.scenarios import ScenarioConfigError
from nnmpc.scenarios.scene_family import SceneFamily, free_motion, scene_family
from nnmpc.sim.campaign import draw_scenarios
from nnmpc.validation import reach_distances

ARMS = ("panda", "ur5")
PANDA_THETA0 = [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]


def cfg_for(arm: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=[f"experiment={arm}_family", "seed=100", *overrides])


@pytest.fixture(scope="module", params=ARMS)
def drawn(request):
    """(arm name, config, robot, draws of robots 0-2 at seed 100)."""
    cfg = cfg_for(request.param)
    return request.param, cfg, build_robot(urdf=request.param), draw_scenarios(cfg, robots=[0, 1, 2])


def _family(cfg) -> dict:
    fam = dict(cfg.scenario.family)
    fam["sample_time"] = float(cfg.sample_time)
    return fam


def test_a_robots_draw_depends_on_seed_and_robot_alone(drawn):
    arm, cfg, _, draws = drawn
    alone = draw_scenarios(cfg, robots=[2])[0].scenario
    s = draws[2].scenario
    np.testing.assert_array_equal(alone.corners, s.corners)
    assert alone.boxes == s.boxes and alone.spheres == s.spheres and alone.mismatch == s.mismatch
    assert alone.family_checks == s.family_checks
    corners = [d.scenario.corners for d in draws]
    assert not np.allclose(corners[0], corners[1]) and not np.allclose(corners[1], corners[2])
    other = draw_scenarios(cfg_for(arm, "seed=101"), robots=[2])[0].scenario
    assert not np.allclose(other.corners, s.corners)


def test_the_drawn_values_are_in_their_ranges(drawn):
    _, cfg, _, draws = drawn
    fam = cfg.scenario.family
    for d in draws:
        s = d.scenario
        edges = np.linalg.norm(np.roll(s.corners, -1, 0) - s.corners, axis=-1)
        assert fam.side[0] - 1e-9 <= edges.min() and edges.max() <= fam.side[1] + 1e-9
        np.testing.assert_allclose(edges[0], edges[2], atol=1e-12)  # a rectangle
        np.testing.assert_allclose(np.dot(s.corners[1] - s.corners[0], s.corners[3] - s.corners[0]), 0.0, atol=1e-12)
        centre = s.corners.mean(0)
        assert np.all(np.asarray(fam.center_low) - 1e-9 <= centre)
        assert np.all(centre <= np.asarray(fam.center_high) + 1e-9)
        assert fam.speed[0] <= s.speed <= fam.speed[1]
        # the laps fill the run: the reference moves until its end
        assert s.hold + s.laps * edges.sum() / s.speed == pytest.approx(s.duration)
        m = s.plant_mismatch
        assert 0 <= float(m.payload) <= 2 and m.pickup is not None and 0 <= m.pickup.mass <= 1
        sph = s.sphere_list[0]
        assert 0 < sph.appear_at < s.duration and np.isnan(s.sphere_positions(sph.appear_at - 0.05)).all()
        assert np.isfinite(s.sphere_positions(sph.appear_at)).all()
        assert np.isnan(s.measure_objects(sph.appear_at - 0.05)).all()
    payloads = [float(d.scenario.plant_mismatch.payload) for d in draws]
    assert len(set(payloads)) == len(payloads)


def test_every_corner_is_reachable(drawn):
    _, _, robot, draws = drawn
    desc = robot.description
    for d in draws:
        dist = reach_distances(robot.kinematics, desc.lower, desc.upper, d.scenario.corners, d.scenario.theta0)
        assert float(dist.max()) < 1e-3


def test_the_obstacles_are_on_the_free_motion_and_off_the_tool_path(drawn):
    _, cfg, robot, draws = drawn
    spec = SceneFamily(_family(cfg), float(cfg.scenario.duration), robot.kinematics.n_capsules)
    radii = robot.kinematics.capsule_radii
    desc = robot.description
    for d in draws:
        s = d.scenario
        times = spec.times()
        ref = s.reference_at(times)
        free = free_motion(robot, s.theta0, ref, times, spec.posture_gain, spec.limit_margin)
        theta = torch.as_tensor(free.theta)
        # the free motion follows the reference after the hold, inside the limits
        tool = robot.kinematics.ee_position(theta).numpy()
        after = times >= s.hold
        assert np.linalg.norm(tool - ref, axis=-1)[after].max() <= spec.ik_tolerance
        assert bool(((theta >= desc.lower) & (theta <= desc.upper)).all())
        seg = robot.kinematics.capsule_segments(theta)
        # the box: the free motion runs into it; every reference point is tool_margin away (closed form)
        (_, box), = s.box_list
        c, h = np.asarray(box.center), np.asarray(box.half_extents)
        d_box = link_obstacle_distances(seg, radii, None, None, torch.as_tensor(c)[None, None].expand(len(times), 1, 3),
                                        torch.as_tensor(h)[None])
        assert float(d_box.min()) < 0
        outside = np.linalg.norm(np.maximum(np.abs(ref - c) - h, 0.0), axis=-1)
        assert outside.min() >= spec.tool_margin
        # the box is clear of the arm at θ0 (it is there from the start)
        seg0 = robot.kinematics.capsule_segments(torch.tensor([s.theta0], dtype=torch.float64))
        d0 = link_obstacle_distances(seg0, radii, None, None, torch.as_tensor(c)[None, None], torch.as_tensor(h)[None])
        assert float(d0.min()) >= spec.box_start_margin
        # the sphere: it meets the free motion after it appears, and never the tool's reference
        sph = s.sphere_list[0]
        here = times >= sph.appear_at - 1e-9
        centres = torch.as_tensor(sph.position(times[here]))[:, None]
        d_sph = link_obstacle_distances(seg[here], radii, centres, torch.tensor([sph.radius], dtype=torch.float64))
        assert float(d_sph.min()) < 0 and float(d_sph[0].min()) >= spec.sphere_appear_margin
        gap = np.linalg.norm(sph.position(times[here]) - ref[here], axis=-1) - sph.radius
        assert gap.min() >= spec.tool_margin
        checks = s.family_checks
        assert checks.box_free_depth_m == pytest.approx(float(d_box.min()), abs=1e-9)
        assert checks.sphere_free_depth_m == pytest.approx(float(d_sph.min()), abs=1e-9)


def _spec(**change):
    fam = {"center_low": [0.3, -0.3, 0.25], "center_high": [0.6, 0.3, 0.6], "link": 4, "sample_time": 0.1}
    fam.update(change)
    return fam


@pytest.mark.parametrize("change, key", [
    ({"side": [0.3, 0.1]}, "scenario.family.side"),
    ({"side": [0.0, 0.1]}, "scenario.family.side"),
    ({"speed": [0.03]}, "scenario.family.speed"),
    ({"hold": 30.0}, "scenario.family.hold"),
    ({"link": 99}, "scenario.family.link"),
    ({"link": 1.5}, "scenario.family.link"),
    ({"center_low": [0.7, 0.0, 0.3]}, "scenario.family.center_low"),
    ({"center_high": [0.6, 0.3]}, "scenario.family.center_high"),
    ({"tries": 0}, "scenario.family.tries"),
    ({"tool_margin": -0.1}, "scenario.family.tool_margin"),
    ({"box": {"depth": [0.05, 0.01]}}, "scenario.family.box.depth"),
    ({"box": {"path_fraction": [0.5, 1.5]}}, "scenario.family.box.path_fraction"),
    ({"sphere": {"radius": [0.0, 0.1]}}, "scenario.family.sphere.radius"),
    ({"sphere": {"lead": [4.0, 2.0]}}, "scenario.family.sphere.lead"),
    ({"sphere": {"colour": "red"}}, "scenario.family.sphere"),
    ({"margin": 0.1}, "scenario.family"),
])
def test_bad_family_values_are_refused_naming_the_key(change, key):
    with pytest.raises(ScenarioConfigError) as err:
        SceneFamily(_spec(**change), 20.0, 12)
    assert str(err.value).startswith(key)
    assert "allowed" in str(err.value)


def test_a_family_out_of_reach_says_so_and_the_family_keys_are_its_own():
    robot = build_robot(urdf="panda")
    far = _spec(center_low=[1.5, 1.5, 1.5], center_high=[1.6, 1.6, 1.6], tries=2)
    with pytest.raises(ScenarioConfigError, match=r"no draw passed the checks in 2 tries.*off the path"):
        scene_family("x", 20.0, robot, far, PANDA_THETA0)
    with pytest.raises(ScenarioConfigError, match=r"cannot be given to a scene family"):
        scene_family("x", 20.0, robot, _spec(), PANDA_THETA0, boxes={})


def test_the_runner_refuses_a_bad_family_value_naming_the_key():
    with pytest.raises(ConfigError, match=r"scenario.family.side=\[0.3, 0.1\] is invalid"):
        draw_scenarios(cfg_for("panda", "scenario.family.side=[0.3,0.1]"), robots=[0])
