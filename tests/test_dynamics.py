"""M, C, G against an independent reference, closed forms and energy identities."""

import math

import pytest
import pytorch_kinematics as pk
import torch
from conftest import planar_chain_urdf
from torch.func import jacrev, jvp

from nnmpc.robot import build_robot, load_description, packaged_urdf
from nnmpc.robot.dynamics import RigidBodyDynamics
from nnmpc.robot.kinematics import SerialChainKinematics

F64 = torch.float64


def _dynamics_for(tmp_path, urdf_text):
    path = tmp_path / "chain.urdf"
    path.write_text(urdf_text)
    return RigidBodyDynamics(SerialChainKinematics(load_description(path)))


class PkLagrangian:
    """Independent reference: link poses from pytorch-kinematics' generic FK, kinetic and
    potential energy from them, and M, C, G by automatic differentiation of the Lagrangian."""

    def __init__(self):
        d = load_description("paper4dof")
        self.chain = pk.build_chain_from_urdf(packaged_urdf("paper4dof").read_bytes()).to(dtype=F64)
        self.frame_index = [self.chain.frame_to_idx[name] for name in d.link_names]
        self.m, self.com, self.inertia = d.masses, d.coms, d.inertias

    def _poses(self, q):  # q (n,) -> R (n,3,3), com (n,3)
        # plain-autograd path (the default analytical backward does not support torch.func)
        mats = self.chain.forward_kinematics_tensor(q[None], analytical_grad=False)[self.frame_index, 0]
        R = mats[:, :3, :3]
        return R, mats[:, :3, 3] + (R @ self.com[..., None])[..., 0]

    def kinetic(self, q, qd):
        (R, c), (Rdot, cdot) = jvp(self._poses, (q,), (qd,))
        omega_skew = Rdot @ R.transpose(-1, -2)
        omega = torch.stack([omega_skew[:, 2, 1], omega_skew[:, 0, 2], omega_skew[:, 1, 0]], -1)
        I_world = R @ self.inertia @ R.transpose(-1, -2)
        rot = 0.5 * (omega[:, None, :] @ I_world @ omega[:, :, None]).sum()
        return 0.5 * (self.m * (cdot**2).sum(-1)).sum() + rot

    def potential(self, q):
        return (self.m * 9.81 * self._poses(q)[1][:, 2]).sum()

    def mass_matrix(self, q):
        return jacrev(jacrev(self.kinetic, argnums=1), argnums=1)(q, torch.zeros_like(q))

    def gravity(self, q):
        return jacrev(self.potential)(q)

    def coriolis(self, q, qd):
        # d/dt (∂T/∂θ̇) − ∂T/∂θ with θ̈ = 0
        _, p_dot = jvp(lambda x: self.mass_matrix(x) @ qd, (q,), (qd,))
        return p_dot - jacrev(self.kinetic, argnums=0)(q, qd)


def test_against_pytorch_kinematics_lagrangian_reference():
    torch.manual_seed(0)
    dyn = build_robot().dynamics
    ref = PkLagrangian()
    q = (torch.rand(6, 4, dtype=F64) * 2 - 1) * 2.5
    qd = torch.randn(6, 4, dtype=F64)
    terms = dyn.terms(q, qd)
    for b in range(q.shape[0]):
        assert torch.allclose(terms.mass_matrix[b], ref.mass_matrix(q[b]), atol=1e-6)
        assert torch.allclose(terms.gravity[b], ref.gravity(q[b]), atol=1e-6)
        assert torch.allclose(terms.coriolis[b], ref.coriolis(q[b], qd[b]), atol=1e-6)


def test_mass_matrix_symmetric_positive_definite():
    dyn = build_robot().dynamics
    q = (torch.rand(256, 4, dtype=F64) * 2 - 1) * 2.96
    M = dyn.mass_matrix(q)
    assert torch.allclose(M, M.transpose(1, 2), atol=1e-14)
    assert torch.linalg.eigvalsh(M).min() > 0


def test_gravity_is_gradient_of_potential():
    dyn = build_robot().dynamics
    q = torch.randn(8, 4, dtype=F64, requires_grad=True)
    (grad,) = torch.autograd.grad(dyn.potential_energy(q).sum(), q)
    assert torch.allclose(grad, dyn.gravity(q.detach()), atol=1e-12)


def test_mdot_minus_2c_skew_identity():
    """θ̇ᵀ (Ṁ θ̇ − 2 C(θ, θ̇)) = 0 (power balance of the rigid body)."""
    dyn = build_robot().dynamics
    q, qd = torch.randn(32, 4, dtype=F64), torch.randn(32, 4, dtype=F64)
    _, Mdot = jvp(dyn.mass_matrix, (q,), (qd,))
    lhs = (qd[:, None] @ Mdot @ qd[..., None])[:, 0, 0]
    rhs = 2 * (qd * dyn.coriolis(q, qd)).sum(-1)
    assert torch.allclose(lhs, rhs, atol=1e-12)


def test_one_link_pendulum_closed_form(tmp_path):
    m, l, g = 2.0, 0.8, 9.81
    dyn = _dynamics_for(tmp_path, planar_chain_urdf([l], [m]))
    q = torch.linspace(-3, 3, 13, dtype=F64)[:, None]
    qd = torch.linspace(-2, 2, 13, dtype=F64)[:, None]
    t = dyn.terms(q, qd)
    assert torch.allclose(t.mass_matrix[:, 0, 0], torch.full((13,), m * l * l / 3, dtype=F64), atol=1e-12)
    # axis -y: positive angle lifts the rod; G = m g (l/2) cos θ
    assert torch.allclose(t.gravity[:, 0], m * g * l / 2 * torch.cos(q[:, 0]), atol=1e-12)
    assert torch.allclose(t.coriolis, torch.zeros_like(qd), atol=1e-12)


def test_planar_two_link_closed_form(tmp_path):
    m1, m2, l1, l2, g = 1.5, 0.7, 0.6, 0.45, 9.81
    dyn = _dynamics_for(tmp_path, planar_chain_urdf([l1, l2], [m1, m2]))
    q, qd = torch.randn(20, 2, dtype=F64), torch.randn(20, 2, dtype=F64)
    c2, s2 = torch.cos(q[:, 1]), torch.sin(q[:, 1])
    I1, I2, r1, r2 = m1 * l1**2 / 12, m2 * l2**2 / 12, l1 / 2, l2 / 2
    M11 = I1 + I2 + m1 * r1**2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2)
    M12 = I2 + m2 * (r2**2 + l1 * r2 * c2)
    M22 = torch.full_like(c2, I2 + m2 * r2**2)
    h = m2 * l1 * r2 * s2
    C = torch.stack([-h * (2 * qd[:, 0] * qd[:, 1] + qd[:, 1] ** 2), h * qd[:, 0] ** 2], -1)
    c1, c12 = torch.cos(q[:, 0]), torch.cos(q[:, 0] + q[:, 1])
    G = torch.stack([(m1 * r1 + m2 * l1) * g * c1 + m2 * r2 * g * c12, m2 * r2 * g * c12], -1)
    t = dyn.terms(q, qd)
    assert torch.allclose(t.mass_matrix, torch.stack([torch.stack([M11, M12], -1), torch.stack([M12, M22], -1)], -2),
                          atol=1e-12)
    assert torch.allclose(t.coriolis, C, atol=1e-12)
    assert torch.allclose(t.gravity, G, atol=1e-12)


def test_float32_and_float64_agree_and_differentiable():
    robot = build_robot()
    q, qd = torch.randn(4, 4, dtype=F64), torch.randn(4, 4, dtype=F64)
    t64 = robot.dynamics.terms(q, qd)
    t32 = build_robot().to(torch.float32).dynamics.terms(q.float(), qd.float())
    assert t32.mass_matrix.dtype == torch.float32
    assert torch.allclose(t32.mass_matrix.double(), t64.mass_matrix, atol=1e-5)
    assert torch.allclose(t32.gravity.double(), t64.gravity, atol=1e-4)
    qg = q.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda x: robot.dynamics.terms(x, qd).coriolis, (qg,))


def test_per_instance_masses_act_on_their_instance_only():
    dyn = build_robot().dynamics
    q = torch.randn(1, 4, dtype=F64).expand(3, 4)
    masses = dyn.nominal_masses.expand(3, 4).clone()
    masses[1, 3] += 2.0
    G = dyn.gravity(q, masses)
    assert torch.allclose(G[0], G[2], atol=0)
    assert not torch.allclose(G[0], G[1])
    assert torch.allclose(G[1], dyn.gravity(q[1:2], masses[1]), atol=1e-14)
    # a heavier link 4 changes no torque that it does not load: joint 4's torque scales with its mass
    assert math.isclose(G[1, 3] / G[0, 3], 2.3 / 0.3, rel_tol=1e-12)


@pytest.mark.parametrize("masses", [None, "random"])
def test_batched_equals_loop(masses):
    dyn = build_robot().dynamics
    q, qd = torch.randn(10, 4, dtype=F64), torch.randn(10, 4, dtype=F64)
    m = None if masses is None else torch.rand(10, 4, dtype=F64) + 0.1
    t = dyn.terms(q, qd, m)
    for b in range(10):
        tb = dyn.terms(q[b : b + 1], qd[b : b + 1], None if m is None else m[b : b + 1])
        for x, y in zip(t, tb, strict=True):
            assert torch.allclose(x[b], y[0], atol=1e-14)
