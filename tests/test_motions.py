"""Obstacle and target motions declared in config (docs/model.md#campaigns, :mod:`nnmpc.scenarios.motions`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nnmpc.errors import ConfigError
from nnmpc.scenarios import Scenario
from nnmpc.scenarios.motions import make_motion
from nnmpc.scenarios.trajectories import paper_sphere_center, paper_target

T = np.linspace(-1.0, 12.0, 27)


THETA0 = (0.0, 0.6, -1.2, 0.6)  # rad: the paper arm at rest

def test_static_and_linear_are_their_closed_forms():
    s = make_motion({"kind": "static", "center": [0.1, 0.2, 0.3]})
    assert s.position(T).shape == (27, 3) and np.all(s.position(T) == [0.1, 0.2, 0.3])
    m = make_motion({"kind": "linear", "start": [1, 0, 0], "velocity": [0, 0.5, -0.1], "t0": 2.0})
    assert np.allclose(m.position(T), np.array([1.0, 0.0, 0.0]) + (T - 2.0)[:, None] * [0.0, 0.5, -0.1])
    assert m.position(3.0).shape == (3,)


def test_circle_stays_on_its_circle_in_the_plane_normal_to_its_axis():
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    c = make_motion({"kind": "circle", "center": [0.5, 0, 0.3], "radius": 0.2, "axis": axis.tolist(),
                     "angular_speed": 0.7, "phase": 0.4})
    p = c.position(T) - [0.5, 0, 0.3]
    assert np.allclose(np.linalg.norm(p, axis=-1), 0.2) and np.allclose(p @ axis, 0.0)
    # angular speed: the angle between successive points is 0.7 rad/s times the step
    dt = T[1] - T[0]
    cos = np.sum(p[1:] * p[:-1], -1) / 0.04
    assert np.allclose(np.arccos(np.clip(cos, -1, 1)), 0.7 * dt)


def test_lissajous_per_axis():
    m = make_motion({"kind": "lissajous", "center": [0, 0, 1], "amplitudes": [0.1, 0.2, 0.0],
                     "frequencies": [0.05, 0.1, 0.0], "phases": [0.0, math.pi / 2, 0.0]})
    p = m.position(T)
    assert np.allclose(p[:, 0], 0.1 * np.sin(2 * math.pi * 0.05 * T))
    assert np.allclose(p[:, 1], 0.2 * np.cos(2 * math.pi * 0.1 * T)) and np.allclose(p[:, 2], 1.0)


@pytest.mark.parametrize("interpolation", ["linear", "cubic"])
def test_waypoints_pass_through_their_points_and_hold_at_the_ends(interpolation):
    pts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.5]]
    m = make_motion({"kind": "waypoints", "times": [0, 2, 3, 7], "points": pts, "interpolation": interpolation})
    assert np.allclose(m.position(np.array([0.0, 2.0, 3.0, 7.0])), pts)
    assert np.allclose(m.position(-5.0), pts[0]) and np.allclose(m.position(100.0), pts[-1])
    mid = m.position(1.0)
    if interpolation == "linear":
        assert np.allclose(mid, [0.5, 0, 0])
    else:  # a natural cubic spline is C²: second differences continuous at an interior knot
        h = 1e-3
        acc = [(m.position(t + h) - 2 * m.position(t) + m.position(t - h)) / h**2 for t in (2.0 - 1e-2, 2.0 + 1e-2)]
        assert np.allclose(acc[0], acc[1], atol=0.2)


def test_paper_motions_are_eqs_50_to_53():
    s = make_motion({"kind": "paper_sphere", "t0": 10.0})
    assert np.allclose(s.position(T), paper_sphere_center(torch.as_tensor(T), t0=10.0).numpy())
    assert np.allclose(make_motion("paper_target").position(T), paper_target(torch.as_tensor(T)).numpy())


@pytest.mark.parametrize(("spec", "message"), [
    ({"kind": "orbit"}, r"motion.kind='orbit' is invalid: allowed one of"),
    ({"kind": "linear", "start": [0, 0], "velocity": [0, 0, 0]}, r"motion.start=\[0, 0\] is invalid: allowed 3"),
    ({"kind": "circle", "center": [0, 0, 0], "radius": -1, "angular_speed": 1}, r"motion.radius=-1 is invalid"),
    ({"kind": "circle", "center": [0, 0, 0], "radius": 1, "angular_speed": 1, "axis": [0, 0, 0]}, "non-zero"),
    ({"kind": "waypoints", "times": [0, 0], "points": [[0, 0, 0]] * 2}, "increasing"),
    ({"kind": "waypoints", "times": [0, 1], "points": [[0, 0, 0]]}, "one per time"),
    ({"kind": "linear", "start": [0, 0, 0]}, "velocity"),
])
def test_bad_motions_name_the_key(spec, message):
    with pytest.raises(ConfigError, match=message):
        make_motion(spec)


def test_a_scenario_with_declared_motions():
    sc = Scenario("moving", 10.0, {"kind": "target", "motion": {"kind": "linear", "start": [0.5, 0, 0.4],
                                                                "velocity": [0, 0.02, 0]}}, THETA0,
                  spheres={"a": {"radius": 0.05, "motion": {"kind": "circle", "center": [0.4, 0, 0.3], "radius": 0.1,
                                                            "angular_speed": 0.5}},
                           "b": {"radius": 0.05, "motion": "static", "center": [0.0, 0.5, 0.2]}})
    assert sc.target_is_moving_object and sc.n_objects == 3
    assert np.allclose(sc.reference_at(2.0), [0.5, 0.04, 0.4])
    objects = sc.measure_objects(2.0)
    assert objects.shape == (3, 3) and np.allclose(objects[1], [0.0, 0.5, 0.2]) and np.allclose(objects[2],
                                                                                             [0.5, 0.04, 0.4])
    with pytest.raises(ConfigError, match="scenario.spheres.a.motion.radius"):
        Scenario("bad", 5.0, {"kind": "point", "point": [0.5, 0, 0.4]}, THETA0,
                 spheres={"a": {"radius": 0.05, "motion": {"kind": "circle", "center": [0, 0, 0], "radius": 0,
                                                           "angular_speed": 1}}})
    with pytest.raises(ConfigError, match="needs a motion"):
        Scenario("bad", 5.0, {"kind": "target"}, THETA0)


def test_spheres_of_many_robots_in_one_call_equal_each_robots_own():
    """world.sphere_centers batches the robots' motions of one class (the paper's sphere with B
    clocks in one evaluation): the centres equal each robot's own, appearances masked alike, and
    robots whose motions differ in class fall back to one call each."""
    from nnmpc.scenarios.motions import PaperSphere, Static
    from nnmpc.scenarios.scenario import MovingSphere
    from nnmpc.sim.world import sphere_centers

    class Robot:
        def __init__(self, motion, appear):
            self.sphere_list = [MovingSphere("s", 0.1, motion, appear)]

    times = np.linspace(0.0, 30.0, 17)
    paper = [Robot(PaperSphere(t0), appear) for t0, appear in ((10.0, 0.0), (3.5, 12.0), (17.25, 29.0))]
    mixed = [*paper, Robot(Static((0.1, 0.2, 0.3)), 5.0)]
    for robots in (paper, mixed):
        got = sphere_centers(robots, times)
        one = np.stack([sphere_centers([r], times)[0] for r in robots])
        assert np.array_equal(np.isnan(got), np.isnan(one))
        np.testing.assert_allclose(got, one, rtol=0, atol=1e-14)
        assert np.isnan(got[1, times < 12.0]).all() and not np.isnan(got[1, times >= 12.0]).any()
    np.testing.assert_allclose(PaperSphere.positions([r.sphere_list[0].motion for r in paper], times)[2],
                               paper_sphere_center(torch.as_tensor(times), t0=17.25).numpy(), rtol=0, atol=1e-14)
