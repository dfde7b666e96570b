"""URDF handling: bytes parsing, lumping of fixed links and locked branches, limits, meshes, errors."""

import math

import numpy as np
import pinocchio as pin
import pytest
import torch
from conftest import planar_chain_urdf

from nnmpc.robot import RobotConfigError, load_description, packaged_urdf
from nnmpc.robot.assets import resolve_uri
from nnmpc.robot.urdf_reader import homogeneous

F64 = torch.float64


def write(tmp_path, text: str, name: str = "robot.urdf"):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8"))
    return path


def inertial(mass, xyz="0 0 0", rpy="0 0 0", i=(0.01, 0.0, 0.0, 0.02, 0.0, 0.03)):
    ixx, ixy, ixz, iyy, iyz, izz = i
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial>')


def joint(name, kind, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 0 1", limit=True):
    lim = '<limit lower="-1.5" upper="2.0" effort="30" velocity="3"/>' if limit else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{lim}</joint>')


L2_INERTIA = (0.02, 0.001, 0.0, 0.03, 0.002, 0.01)
HAND_INERTIA = (0.004, 0.0, 0.001, 0.005, 0.0, 0.006)


def arm_with_hand() -> str:
    """base -j1-> l1 -j2-> l2 -fixed-> hand (inertia, rotated) -fixed-> tcp; hand -prismatic-> finger."""
    return "\n".join([
        '<?xml version="1.0" encoding="utf-8"?>', '<robot name="handy">',
        '<link name="base"/>',
        f'<link name="l1">{inertial(2.0, "0 0 0.2")}</link>',
        f'<link name="l2">{inertial(1.0, "0.1 0.0 0.0", "0.3 -0.2 0.5", L2_INERTIA)}</link>',
        f'<link name="hand">{inertial(0.5, "0.0 0.02 0.05", "0.1 0.2 0.3", HAND_INERTIA)}</link>',
        '<link name="tcp"/>',
        f'<link name="finger">{inertial(0.1, "0 0.01 0.02")}</link>',
        joint("j1", "revolute", "base", "l1", "0 0 0.1"),
        joint("j2", "revolute", "l1", "l2", "0 0 0.4", "0 1.5707963267948966 0", "0 1 0"),
        joint("mount", "fixed", "l2", "hand", "0.3 0 0", "0 0 0.7", limit=False),
        joint("tcp_joint", "fixed", "hand", "tcp", "0 0 0.1", limit=False),
        joint("finger_joint", "prismatic", "hand", "finger", "0 0 0.05", axis="0 1 0"),
        "</robot>",
    ])


def test_encoding_declaration_is_parsed(tmp_path):
    """UR5's file starts with an encoding declaration (lxml refuses such a str)."""
    assert packaged_urdf("ur5").read_bytes().startswith(b'<?xml version="1.0" encoding="utf-8"?>')
    d = load_description("ur5", "tool0")
    assert d.n_joints == 6
    d = load_description(write(tmp_path, arm_with_hand()), "tcp")
    assert d.joint_names == ("j1", "j2")


def test_numbers_are_read_in_float64(tmp_path):
    text = planar_chain_urdf([0.123456789012345, 0.3], [1.0, 1.0]).replace(
        '<origin xyz="0.123456789012345 0 0"/><axis', '<origin xyz="0.123456789012345 1e-10 0"/><axis')
    d = load_description(write(tmp_path, text))
    assert d.joint_origins[1, 0, 3].item() == 0.123456789012345
    assert d.joint_origins[1, 1, 3].item() == 1e-10


def test_fixed_links_and_locked_branch_are_lumped_exactly(tmp_path):
    """l2 + hand (fixed, rotated frame and inertial frame) + finger (prismatic, held at 0): one
    body with the total mass, the common COM and the parallel-axis inertia."""
    d = load_description(write(tmp_path, arm_with_hand()), "tcp")
    assert d.locked_joints == ("finger_joint",)
    assert d.lumped_links[1] == ("l2", "finger", "hand", "tcp")
    assert d.base_links == ("base",)
    bodies = []
    T_hand = homogeneous((0.3, 0, 0), (0, 0, 0.7))
    T_finger = T_hand @ homogeneous((0, 0, 0.05))
    for T, m, xyz, rpy, (ixx, ixy, ixz, iyy, iyz, izz) in [
        (np.eye(4), 1.0, (0.1, 0, 0), (0.3, -0.2, 0.5), L2_INERTIA),
        (T_hand, 0.5, (0, 0.02, 0.05), (0.1, 0.2, 0.3), HAND_INERTIA),
        (T_finger, 0.1, (0, 0.01, 0.02), (0, 0, 0), (0.01, 0.0, 0.0, 0.02, 0.0, 0.03)),
    ]:
        F = T @ homogeneous(xyz, rpy)
        I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        bodies.append((m, F[:3, 3], F[:3, :3] @ I @ F[:3, :3].T))
    mass = sum(m for m, _, _ in bodies)
    com = sum(m * c for m, c, _ in bodies) / mass
    inertia = sum(I + m * ((c - com) @ (c - com) * np.eye(3) - np.outer(c - com, c - com)) for m, c, I in bodies)
    assert d.masses[1].item() == pytest.approx(1.6, abs=1e-15)
    assert np.abs(d.coms[1].numpy() - com).max() < 1e-15
    assert np.abs(d.inertias[1].numpy() - inertia).max() < 1e-15
    # the tool transform folds both fixed joints: l2 -> hand -> tcp
    assert np.abs(d.tool.numpy() - T_hand @ homogeneous((0, 0, 0.1))).max() < 1e-15


def test_lumped_inertia_matches_pinocchio_reduced_model(tmp_path):
    path = write(tmp_path, arm_with_hand())
    d = load_description(path, "tcp")
    model = pin.buildModelFromUrdf(str(path))
    model = pin.buildReducedModel(model, [model.getJointId("finger_joint")], pin.neutral(model))
    Y = model.inertias[model.getJointId("j2")]
    assert Y.mass == pytest.approx(d.masses[1].item(), abs=1e-14)
    assert np.abs(Y.lever - d.coms[1].numpy()).max() < 1e-14
    assert np.abs(Y.inertia - d.inertias[1].numpy()).max() < 1e-14


def test_panda_fingers_are_locked_and_lumped_into_link7():
    d = load_description("panda", "panda_hand_tcp")
    assert d.n_joints == 7
    assert d.locked_joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert set(d.lumped_links[6]) == {"panda_link7", "panda_link8", "panda_hand", "panda_hand_tcp",
                                      "panda_leftfinger", "panda_rightfinger"}
    assert d.masses[6].item() == pytest.approx(0.735522 + 0.73 + 2 * 0.015, abs=1e-12)
    assert d.base_links == ("panda_link0",)
    assert d.tool[2, 3].item() == pytest.approx(0.107 + 0.1034, abs=1e-15)


def test_limits_per_joint_from_the_urdf():
    d = load_description("panda", "panda_hand_tcp")
    assert (d.lower[3].item(), d.upper[3].item()) == (-3.0718, -0.0698)
    assert (d.lower[5].item(), d.upper[5].item()) == (-0.0175, 3.7525)
    assert d.effort_limits.tolist() == [87.0] * 4 + [12.0] * 3
    assert d.velocity_limits.tolist() == [2.175] * 4 + [2.61] * 3
    u = load_description("ur5", "tool0")
    assert u.effort_limits.tolist() == [150.0] * 3 + [28.0] * 3
    assert u.upper[2].item() == pytest.approx(math.pi, abs=1e-10)
    assert u.upper[0].item() == pytest.approx(2 * math.pi, abs=1e-10)


def test_continuous_joints_get_pi_or_the_configured_range(tmp_path):
    text = planar_chain_urdf([0.5, 0.4], [1.0, 1.0]).replace(
        '<joint name="j1" type="revolute">', '<joint name="j1" type="continuous">')
    path = write(tmp_path, text)
    d = load_description(path)
    assert d.joint_types == ("continuous", "revolute")
    assert (d.lower[0].item(), d.upper[0].item()) == (-math.pi, math.pi)
    assert (d.lower[1].item(), d.upper[1].item()) == (-3.0, 3.0)
    d = load_description(path, continuous_range=(-6.0, 6.0))
    assert (d.lower[0].item(), d.upper[0].item()) == (-6.0, 6.0)


def test_load_description_keeps_its_two_positional_arguments():
    d = load_description(packaged_urdf("ur5"), "ee_link")
    assert d.ee_link == "ee_link" and d.n_joints == 6


def test_packaged_robots_come_from_example_robot_data():
    for name, tail in [("panda", "panda_description/urdf/panda_collision.urdf"),
                       ("ur5", "ur_description/urdf/ur5_robot.urdf")]:
        path = packaged_urdf(name)
        assert path.is_file()
        assert path.as_posix().endswith("share/example-robot-data/robots/" + tail)


@pytest.mark.parametrize(("name", "ee", "links"), [
    ("panda", "panda_hand_tcp", 7),
    ("ur5", "tool0", 6),
])
def test_meshes_exist_for_every_link(name, ee, links):
    d = load_description(name, ee)
    meshes = d.meshes
    assert {m.link for m in meshes} == set(range(-1, links))
    for m in meshes:
        assert m.path.is_file() and m.path.suffix == ".stl"
        assert m.transform.shape == (4, 4) and m.scale == (1.0, 1.0, 1.0)
    sources = {m.source for m in meshes}
    # UR5: DAE visuals, STL collision meshes; Panda: DAE visuals and primitive collisions, STLs beside
    assert sources == ({"collision"} if name == "ur5" else {"substitute"})
    hand = [m for m in meshes if m.urdf_link == ("panda_hand" if name == "panda" else "wrist_3_link")]
    assert len(hand) == 1 and hand[0].link == links - 1


def test_package_uri_resolution(tmp_path):
    pkg = tmp_path / "my_robot_description"
    (pkg / "meshes").mkdir(parents=True)
    (pkg / "urdf").mkdir()
    (pkg / "meshes" / "a.stl").write_bytes(b"solid a\nendsolid a\n")
    assert resolve_uri("package://my_robot_description/meshes/a.stl", pkg / "urdf") == pkg / "meshes" / "a.stl"
    assert resolve_uri("../meshes/a.stl", pkg / "urdf") == pkg / "urdf" / ".." / "meshes" / "a.stl"
    assert resolve_uri(f"file://{pkg}/meshes/a.stl", tmp_path) == pkg / "meshes" / "a.stl"
    assert resolve_uri("package://my_robot_description/meshes/missing.stl", pkg / "urdf") is None


def _bad(tmp_path, text, ee=None):
    return load_description(write(tmp_path, text), ee)


@pytest.mark.parametrize(("text", "ee", "message"), [
    ("<robot name='x'><link name='a'/>", None, "cannot parse"),
    ("<sdf/>", None, "expected <robot>"),
    (arm_with_hand(), None, "several leaf links"),
    (arm_with_hand(), "nowhere", "unknown link 'nowhere'"),
    (arm_with_hand(), "finger", "finger_joint.*prismatic"),
    (arm_with_hand().replace('<joint name="finger_joint" type="prismatic"><parent link="hand"/>',
                             '<joint name="finger_joint" type="prismatic"><parent link="l1"/>')
     .replace('<child link="finger"/>', '<child link="l2"/>'), "tcp", "two parent joints"),
    (arm_with_hand().replace('<link name="tcp"/>', '<link name="tcp"/><link name="island"/>'), "tcp",
     "one root link"),
    (arm_with_hand().replace('type="revolute"', 'type="fixed"'), "tcp", "no revolute joint"),
    (arm_with_hand().replace('<parent link="l1"/>', '<parent link="ghost"/>'), "tcp", "'ghost' is not defined"),
    (arm_with_hand().replace('<mass value="2.0"/>', '<mass value="-2.0"/>'), "tcp", "must be >= 0"),
    (arm_with_hand().replace('lower="-1.5" upper="2.0"', 'lower="2.0" upper="-1.5"', 1), "tcp", "lower limit"),
])
def test_bad_urdf_is_refused_with_the_reason(tmp_path, text, ee, message):
    with pytest.raises(RobotConfigError, match=message):
        _bad(tmp_path, text, ee)


def test_missing_file_and_unknown_packaged_name():
    with pytest.raises(RobotConfigError, match="robot.urdf: file not found"):
        load_description("/nonexistent/arm.urdf")
    with pytest.raises(RobotConfigError, match="unknown packaged robot"):
        packaged_urdf("kuka")
