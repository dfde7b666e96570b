"""Kinematics and M, C, G of the paper arm, the Panda and the UR5 against pinocchio, to 1e-9.

pinocchio parses the URDF itself (``pin.buildModelFromUrdf``, fixed links merged into their
parent body; the Panda's finger joints locked at zero with ``pin.buildReducedModel``), so these
tests check nnmpc's own parsing, lumping and dynamics against an independent implementation.
"""

import numpy as np
import pinocchio as pin
import pytest
import torch

from nnmpc.robot import build_robot, load_description
from nnmpc.robot.backends.pinocchio_backend import build_pinocchio_model

F64 = torch.float64
ROBOTS = [("paper4dof", None), ("panda", "panda_hand_tcp"), ("ur5", "tool0")]


def reference_model(name: str):
    d = load_description(name, dict(ROBOTS)[name])
    model = pin.buildModelFromUrdf(d.urdf_path)
    locked = [model.getJointId(j) for j in d.locked_joints]
    if locked:
        model = pin.buildReducedModel(model, locked, pin.neutral(model))
    return d, model


def random_states(d, count: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    lo, hi = d.lower.clamp(min=-np.pi), d.upper.clamp(max=np.pi)
    q = lo + (hi - lo) * torch.rand(count, d.n_joints, generator=gen, dtype=F64)
    qd = 2.0 * torch.randn(count, d.n_joints, generator=gen, dtype=F64)
    return q, qd


def test_reduced_models_have_the_chain_joints():
    for name, _ in ROBOTS:
        d, model = reference_model(name)
        assert [model.names[i] for i in range(1, model.njoints)] == list(d.joint_names)


@pytest.mark.parametrize(("name", "ee"), ROBOTS)
def test_frames_and_end_effector_match_pinocchio(name, ee):
    d, model = reference_model(name)
    data = model.createData()
    kin = build_robot(name).kinematics
    q, _ = random_states(d, 16, seed=1)
    frames = kin.frames(q)
    ee_id = model.getFrameId(d.ee_link)
    for b in range(q.shape[0]):
        pin.framesForwardKinematics(model, data, q[b].numpy())
        for j, joint in enumerate(d.joint_names):
            M = data.oMi[model.getJointId(joint)]
            assert np.abs(frames.rotations[b, j].numpy() - M.rotation).max() < 1e-9
            assert np.abs(frames.origins[b, j].numpy() - M.translation).max() < 1e-9
            axis = M.rotation @ d.axes[j].numpy()
            assert np.abs(frames.axes[b, j].numpy() - axis).max() < 1e-9
        assert np.abs(frames.ee[b].numpy() - data.oMf[ee_id].translation).max() < 1e-9


@pytest.mark.parametrize(("name", "ee"), ROBOTS)
def test_mass_coriolis_gravity_match_pinocchio(name, ee):
    d, model = reference_model(name)
    data = model.createData()
    dyn = build_robot(name).dynamics
    q, qd = random_states(d, 16, seed=2)
    terms = dyn.terms(q, qd)
    scale = max(1.0, float(terms.mass_matrix.abs().max()))
    for b in range(q.shape[0]):
        qb, vb = q[b].numpy(), qd[b].numpy()
        M = pin.crba(model, data, qb)
        M = np.triu(M) + np.triu(M, 1).T
        G = pin.computeGeneralizedGravity(model, data, qb)
        C = pin.nonLinearEffects(model, data, qb, vb) - G  # the C(q, q̇) q̇ terms
        assert np.abs(terms.mass_matrix[b].numpy() - M).max() < 1e-9 * scale
        assert np.abs(terms.gravity[b].numpy() - G).max() < 1e-9 * max(1.0, np.abs(G).max())
        assert np.abs(terms.coriolis[b].numpy() - C).max() < 1e-9 * max(1.0, np.abs(C).max())


@pytest.mark.parametrize(("name", "ee"), ROBOTS)
def test_backend_model_from_the_description_equals_the_urdf_model(name, ee):
    """The plant's pinocchio model is built from nnmpc's description, not from the file: its
    mass matrix and bias forces equal those of pinocchio's own URDF model."""
    d, ref = reference_model(name)
    robot = build_robot(name)
    ours = build_pinocchio_model(robot)
    ours.armature = np.zeros(ours.nv)
    a, b = ref.createData(), ours.createData()
    q, qd = random_states(d, 4, seed=3)
    for k in range(q.shape[0]):
        qk, vk = q[k].numpy(), qd[k].numpy()
        Ma, Mb = pin.crba(ref, a, qk), pin.crba(ours, b, qk)
        assert np.abs(np.triu(Ma) - np.triu(Mb)).max() < 1e-9 * max(1.0, np.abs(Ma).max())
        na, nb = pin.nonLinearEffects(ref, a, qk, vk), pin.nonLinearEffects(ours, b, qk, vk)
        assert np.abs(na - nb).max() < 1e-9 * max(1.0, np.abs(na).max())
