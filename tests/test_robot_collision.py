"""Collision capsules: from URDF primitives, declared in the config, or joint to joint; placement,
plausibility against the meshes, and the kinematics API."""

import numpy as np
import pinocchio as pin
import pytest
import torch
from conftest import planar_chain_urdf

from nnmpc.robot import RobotConfigError, build_robot, load_description
from nnmpc.robot.collision import (
    CapsuleSet,
    adjacent_link_gaps,
    build_capsules,
    drop_contained,
    fit_capsule,
    mesh_coverage,
    shape_capsule,
)
from nnmpc.robot.description import CollisionShape
from nnmpc.robot.urdf_reader import homogeneous

F64 = torch.float64


def inside_capsule(p, cap):
    a, b, r = cap
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) <= r + 1e-12


def test_primitives_become_capsules_that_contain_them():
    rng = np.random.default_rng(0)
    T = homogeneous((0.1, -0.2, 0.3), (0.4, -0.5, 0.6))
    cyl = shape_capsule(CollisionShape(0, "l", "cylinder", T, (0.05, 0.3)))
    assert np.allclose(cyl[0], T[:3, 3] - 0.15 * T[:3, 2]) and np.allclose(cyl[1], T[:3, 3] + 0.15 * T[:3, 2])
    assert cyl[2] == 0.05
    sph = shape_capsule(CollisionShape(0, "l", "sphere", T, (0.07,)))
    assert np.array_equal(sph[0], T[:3, 3]) and np.array_equal(sph[1], T[:3, 3]) and sph[2] == 0.07
    box = shape_capsule(CollisionShape(0, "l", "box", T, (0.1, 0.4, 0.2)))
    assert np.allclose(box[1] - box[0], 0.4 * T[:3, 1]) and box[2] == pytest.approx(0.5 * np.hypot(0.1, 0.2))
    assert shape_capsule(CollisionShape(0, "l", "mesh", T, (1.0, 1.0, 1.0), "x.stl")) is None
    # points inside each primitive (in its own frame) lie inside its capsule
    u = rng.random((2000, 3))
    rho, phi = 0.05 * np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    pts = {"cylinder": np.stack([rho * np.cos(phi), rho * np.sin(phi), 0.3 * (u[:, 2] - 0.5)], 1),
           "box": (u - 0.5) * np.array([0.1, 0.4, 0.2])}
    for kind, cap in (("cylinder", cyl), ("box", box)):
        world = pts[kind] @ T[:3, :3].T + T[:3, 3]
        assert inside_capsule(world, cap).all()


def test_contained_capsules_are_dropped_and_others_kept():
    z = np.zeros(3)
    caps = CapsuleSet.of([
        (0, np.array([0, 0, -0.1]), np.array([0, 0, 0.1]), 0.05, "tube"),
        (0, np.array([0, 0, 0.1]), np.array([0, 0, 0.1]), 0.05, "end sphere"),  # inside: dropped
        (0, np.array([0, 0, 0.1]), np.array([0, 0, 0.1]), 0.06, "fatter sphere"),  # pokes out: kept
        (1, z, z, 0.01, "other link"),  # inside the tube in space, but on another link: kept
        (0, np.array([0, 0, -0.1]), np.array([0, 0, 0.1]), 0.05, "duplicate"),  # same as the first
    ])
    kept = drop_contained(caps)
    assert kept.names == ("tube", "fatter sphere", "other link")


def test_panda_capsules_come_from_its_urdf_primitives():
    kin = build_robot("panda").kinematics
    caps = kin.capsules
    assert len(caps) == 12 and set(caps.links) == set(range(7))
    # link 1: cylinder at z = -0.1915, length 0.283, radius 0.09, in the link frame
    i = caps.names.index("panda_link1/cylinder0")
    assert np.allclose(caps.points[i], [[0, 0, -0.333], [0, 0, -0.05]], atol=1e-12) and caps.radii[i] == 0.09
    # the hand (lumped into link 7) keeps its cylinder (its end spheres lie inside), the fingers theirs
    assert [name for name in caps.names if name.startswith("panda_hand/")] == ["panda_hand/cylinder0"]
    assert sum("finger/" in name for name in caps.names) == 2
    assert kin.capsule_links.dtype == torch.long and kin.capsule_radii.shape == (12,)


def test_ur5_capsules_are_declared_in_its_config():
    kin = build_robot("ur5").kinematics
    assert kin.n_capsules == 10 and all(name.split("/")[1].startswith("config") for name in kin.capsules.names)
    assert list(kin.capsules.links) == [0, 1, 1, 1, 2, 2, 2, 3, 4, 5]


def test_paper_arm_keeps_one_chain_capsule_per_link():
    kin = build_robot().kinematics
    assert kin.capsules.names == ("link1/chain", "link2/chain", "link3/chain", "link4/chain")
    assert kin.capsule_radii.tolist() == [0.03] * 4


@pytest.mark.parametrize(("name", "ee"), [("paper4dof", None), ("panda", "panda_hand_tcp"), ("ur5", "tool0")])
def test_capsule_end_points_follow_pinocchio_frames(name, ee):
    """World end points = the link's pinocchio placement applied to the link-frame points."""
    robot = build_robot(name)
    d, kin = robot.description, robot.kinematics
    model = pin.buildModelFromUrdf(d.urdf_path)
    locked = [model.getJointId(j) for j in d.locked_joints]
    if locked:
        model = pin.buildReducedModel(model, locked, pin.neutral(model))
    data = model.createData()
    q = torch.tensor(robot.run_defaults["theta0"], dtype=F64)[None] + 0.1 * torch.randn(3, d.n_joints, dtype=F64)
    seg = kin.capsule_segments(q)
    for b in range(3):
        pin.forwardKinematics(model, data, q[b].numpy())
        for c, link in enumerate(kin.capsules.links):
            M = data.oMi[model.getJointId(d.joint_names[link])]
            ref = kin.capsules.points[c] @ M.rotation.T + M.translation
            assert np.abs(seg[b, c].numpy() - ref).max() < 1e-9


def test_ur5_capsules_contain_its_collision_meshes():
    robot = build_robot("ur5")
    cover = mesh_coverage(robot.kinematics, robot.run_defaults["theta0"])
    assert set(cover) == set(robot.description.link_names)
    assert min(cover.values()) == 1.0
    # and are not much larger: no capsule reaches more than 5 cm beyond its link mesh's bounding box
    from nnmpc.robot.meshes import sample_surface

    caps = robot.kinematics.capsules
    for j in range(robot.n_joints):
        pts = np.concatenate([sample_surface(m, 5000) for m in robot.description.meshes if m.link == j])
        lo, hi = pts.min(0), pts.max(0)
        for c in (c for c in range(len(caps)) if caps.links[c] == j):
            for p in caps.points[c]:
                assert (p - caps.radii[c] >= lo - 0.05).all() and (p + caps.radii[c] <= hi + 0.05).all()


def test_panda_primitives_cover_its_meshes_up_to_a_few_cm():
    """Franka's own collision primitives (panda_collision.urdf) against the STL meshes of
    panda.urdf: each link's mesh surface is at least 85 % inside the capsules, all of it within
    4 cm of them (link 5's housing sticks out most)."""
    robot = build_robot("panda")
    q = robot.run_defaults["theta0"]
    tight, loose = mesh_coverage(robot.kinematics, q), mesh_coverage(robot.kinematics, q, margin=0.04)
    assert min(tight.values()) > 0.85
    assert min(loose.values()) == 1.0


@pytest.mark.parametrize("name", ["paper4dof", "panda", "ur5"])
def test_capsules_of_consecutive_links_touch_at_the_start_posture(name):
    robot = build_robot(name)
    kin = robot.kinematics
    q = torch.tensor([robot.run_defaults["theta0"]], dtype=F64)
    gaps = adjacent_link_gaps(kin.capsule_segments(q)[0].numpy(), kin.capsule_radii.numpy(), kin.capsules.links,
                              robot.n_joints)
    assert np.isfinite(gaps).all() and (gaps <= 0).all()


def test_fit_capsule_contains_the_points_and_is_tight_for_a_cylinder():
    rng = np.random.default_rng(1)
    u = rng.random((5000, 3))
    phi = 2 * np.pi * u[:, 0]
    pts = np.stack([0.04 * np.cos(phi), 0.04 * np.sin(phi), 0.5 * u[:, 1]], 1)  # a tube, radius 4 cm, 0.5 m
    a, b, r = fit_capsule(pts)
    assert inside_capsule(pts, (a, b, r)).all()
    assert r == pytest.approx(0.04, abs=1e-3) and np.linalg.norm(b - a) > 0.4


def test_batched_capsules_equal_looped_and_are_differentiable():
    kin = build_robot("panda").kinematics
    q = torch.randn(5, 7, dtype=F64)
    batched = kin.capsule_segments(q)
    assert batched.shape == (5, 12, 2, 3)
    looped = torch.cat([kin.capsule_segments(q[i : i + 1]) for i in range(5)])
    assert torch.allclose(batched, looped, atol=1e-15)
    x = q[:2].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda t: kin.capsule_segments(t), (x,))


def test_declared_capsules_override_urdf_ones_per_link():
    d = load_description("panda", "panda_hand_tcp")
    caps = build_capsules(d, {"panda_hand": [{"center": [0, 0, 0.05], "radius": 0.1}], "panda_link3": []})
    assert 2 not in caps.links  # link 3 declared empty
    link7 = [caps.names[i] for i in range(len(caps)) if caps.links[i] == 6]
    assert link7 == ["panda_hand/config0"]  # declared on a lumped link: link 7 takes only it
    i = caps.names.index("panda_hand/config0")
    assert np.allclose(caps.points[i, 0], d.placements["panda_hand"].transform[:3, 3] +
                       d.placements["panda_hand"].transform[:3, :3] @ [0, 0, 0.05])
    assert set(build_capsules(d, "chain").names) == {f"panda_link{i}/chain" for i in range(1, 8)}


@pytest.mark.parametrize(("spec", "message"), [
    ({"no_such_link": []}, "unknown URDF link"),
    ({"panda_link0": [{"center": [0, 0, 0], "radius": 0.1}]}, "fixed to the world"),
    ({"panda_link1": [{"from": [0, 0, 0], "radius": 0.1}]}, "needs from and to"),
    ({"panda_link1": [{"center": [0, 0], "radius": 0.1}]}, r"panda_link1\[0\]\.center"),
    ({"panda_link1": [{"center": [0, 0, 0], "radius": -0.1}]}, r"panda_link1\[0\]\.radius"),
    ({"panda_link1": [{"center": [0, 0, 0], "radius": 0.1, "colour": "red"}]}, "unknown key"),
    ({"panda_link1": {"center": [0, 0, 0]}}, "expected a list"),
    ("spheres", "not one of auto, chain, urdf"),
])
def test_bad_capsule_declarations_name_the_key(spec, message):
    d = load_description("panda", "panda_hand_tcp")
    with pytest.raises(RobotConfigError, match=message):
        build_capsules(d, spec)


def test_urdf_without_collision_shapes_falls_back_to_chain_capsules(tmp_path):
    path = tmp_path / "chain.urdf"
    path.write_text(planar_chain_urdf([0.5, 0.4], [1.0, 1.0]))
    caps = build_capsules(load_description(path), "auto", link_radius=0.02)
    assert caps.names == ("l1/chain", "l2/chain") and caps.radii.tolist() == [0.02, 0.02]
    assert np.allclose(caps.points[0], [[0, 0, 0], [0.5, 0, 0]]) and np.allclose(caps.points[1, 1], [0.4, 0, 0])
