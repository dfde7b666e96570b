"""Kinematics against eq. [1] and against pytorch-kinematics' generic forward kinematics."""

import pytorch_kinematics as pk
import torch

from nnmpc.robot import build_robot, load_description, packaged_urdf


def eq1(q, l2=0.5, l3=0.4, l4=0.3):
    """Eq. [1] (docs/model.md#eq-1), written out independently of the description."""
    a2, a3 = q[:, 1], q[:, 1] + q[:, 2]
    a4 = a3 + q[:, 3]
    r = l2 * torch.cos(a2) + l3 * torch.cos(a3) + l4 * torch.cos(a4)
    z = l2 * torch.sin(a2) + l3 * torch.sin(a3) + l4 * torch.sin(a4)
    return torch.stack([torch.cos(q[:, 0]) * r, torch.sin(q[:, 0]) * r, z], -1)


def test_ee_matches_eq1_float64():
    kin = build_robot().kinematics
    q = (torch.rand(500, 4, dtype=torch.float64) * 2 - 1) * 2.96
    assert torch.allclose(kin.ee_position(q), eq1(q), atol=1e-6, rtol=0)


def test_description_reads_table1():
    d = load_description("paper4dof")
    assert d.joint_names == ("joint1", "joint2", "joint3", "joint4")
    assert torch.allclose(d.masses, torch.tensor([1.0, 0.5, 0.4, 0.3], dtype=torch.float64))
    # thin rods: inertia m l^2 / 12 about the transverse axes, none about the rod axis
    assert torch.allclose(d.inertias[3].diagonal(), torch.tensor([0.0, 0.3 * 0.09 / 12, 0.3 * 0.09 / 12],
                                                                 dtype=torch.float64))
    assert torch.allclose(d.upper, torch.full((4,), 170 * torch.pi / 180, dtype=torch.float64))


def test_frames_match_pytorch_kinematics():
    chain = pk.build_chain_from_urdf(packaged_urdf("paper4dof").read_bytes()).to(dtype=torch.float64)
    kin = build_robot().kinematics
    q = (torch.rand(64, 4, dtype=torch.float64) * 2 - 1) * 2.9
    ref = chain.forward_kinematics(q)
    frames = kin.frames(q)
    for j, link in enumerate(["link1", "link2", "link3", "link4"]):
        m = ref[link].get_matrix()
        assert torch.allclose(frames.origins[:, j], m[:, :3, 3], atol=1e-6)
        assert torch.allclose(frames.rotations[:, j], m[:, :3, :3], atol=1e-6)
    assert torch.allclose(frames.ee, ref["ee"].get_matrix()[:, :3, 3], atol=1e-6)


def test_capsules_span_joint_origins_and_are_differentiable():
    kin = build_robot().kinematics
    q = torch.zeros(1, 4, dtype=torch.float64)
    seg = kin.capsule_segments(q)
    assert seg.shape == (1, 4, 2, 3)
    # stretched arm along +x: link 1 from the base to the shoulder, then 0.5, 0.4, 0.3 m along x
    expected = torch.tensor([[[0, 0, -1.0], [0, 0, 0]], [[0, 0, 0], [0.5, 0, 0]], [[0.5, 0, 0], [0.9, 0, 0]],
                             [[0.9, 0, 0], [1.2, 0, 0]]], dtype=torch.float64)
    assert torch.allclose(seg[0], expected, atol=1e-12)
    q = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: kin.capsule_segments(x), (q,))


def test_batched_equals_loop():
    kin = build_robot().kinematics
    q = torch.randn(16, 4, dtype=torch.float64)
    batched = kin.capsule_segments(q)
    looped = torch.cat([kin.capsule_segments(q[i : i + 1]) for i in range(16)])
    assert torch.equal(batched, looped) or torch.allclose(batched, looped, atol=1e-15)


def test_bad_shape_names_argument():
    kin = build_robot().kinematics
    try:
        kin.ee_position(torch.zeros(3, 5))
    except ValueError as e:
        assert "q:" in str(e) and "(B, 4)" in str(e)
    else:
        raise AssertionError("expected ValueError")
