"""Rigid-body dynamics of a serial revolute chain: M(θ), C(θ, θ̇), G(θ).

The joint-space equation is M(θ) θ̈ + C(θ, θ̇) + G(θ) = τ (the rigid-body part of docs/model.md#plant /
paper eq. [7]); C is the Coriolis/centrifugal torque vector (not the matrix). Everything is read
from the :class:`~nnmpc.robot.description.SerialChainDescription`, vectorised over links with the
geometric Jacobians of every link's centre of mass:

    M = Σ_i m_i J_vᵢᵀ J_vᵢ + J_ωᵢᵀ I_i J_ωᵢ
    C = Σ_i m_i J_vᵢᵀ (J̇_vᵢ θ̇) + J_ωᵢᵀ (I_i J̇_ωᵢ θ̇ + ω_i × I_i ω_i)
    G = −Σ_i m_i J_vᵢᵀ g

Per-instance link masses (B, n) are supported: a link's inertia tensor scales with its mass
(uniform density, fixed shape), which is how scenario S4's heavier link 4 is modelled.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from nnmpc.robot._linalg import mm, mv
from nnmpc.robot.description import SerialChainDescription
from nnmpc.robot.kinematics import ChainFrames, SerialChainKinematics


class DynamicsTerms(NamedTuple):
    """mass_matrix (B, n, n) kg m²; coriolis (B, n) N m; gravity (B, n) N m."""

    mass_matrix: torch.Tensor
    coriolis: torch.Tensor
    gravity: torch.Tensor


class RigidBodyDynamics(nn.Module):
    """Batched, differentiable M, C, G for a serial revolute chain.

    Args:
        kinematics: the chain's kinematics (shares the description).
        gravity: gravitational acceleration in m/s², acting along −z of the world frame.
    """

    nominal_masses: torch.Tensor
    com_local: torch.Tensor
    inertia_per_kg: torch.Tensor
    gravity_vector: torch.Tensor
    chain_mask: torch.Tensor

    def __init__(self, kinematics: SerialChainKinematics, gravity: float = 9.81):
        super().__init__()
        d: SerialChainDescription = kinematics.description
        self.kinematics = kinematics
        self.n_joints = d.n_joints
        masses = d.masses
        per_kg = torch.where(masses[:, None, None] > 0, d.inertias / masses.clamp_min(1e-300)[:, None, None],
                             torch.zeros_like(d.inertias))
        self.register_buffer("nominal_masses", masses.clone())
        self.register_buffer("com_local", d.coms.clone())
        self.register_buffer("inertia_per_kg", per_kg)
        self.register_buffer("gravity_vector", torch.tensor([0.0, 0.0, -float(gravity)], dtype=torch.float64))
        n = d.n_joints
        # mask[i, j] = 1 where joint j moves link i (j <= i) in a serial chain
        self.register_buffer("chain_mask", torch.tril(torch.ones(n, n, dtype=torch.float64)))

    def _masses(self, masses: torch.Tensor | None, batch: int) -> torch.Tensor:
        if masses is None:
            return self.nominal_masses.expand(batch, self.n_joints)
        if masses.shape[-1] != self.n_joints:
            raise ValueError(f"masses: expected (B, {self.n_joints}) or ({self.n_joints},), got {tuple(masses.shape)}")
        return masses.to(self.nominal_masses.dtype).expand(batch, self.n_joints)

    def _link_jacobians(self, f: ChainFrames):
        """COM positions (B, n, 3), world inertias (B, n, 3, 3) per kg, J_v (B, n_link, n_joint, 3)."""
        com = f.origins + mv(f.rotations, self.com_local)
        inertia = mm(mm(f.rotations, self.inertia_per_kg), f.rotations.transpose(-1, -2))
        mask = self.chain_mask[..., None]
        z = f.axes[:, None]  # (B, 1, n_joint, 3)
        jv = torch.linalg.cross(z.expand(-1, self.n_joints, -1, -1), com[:, :, None] - f.origins[:, None]) * mask
        return com, inertia, jv

    def terms(self, q: torch.Tensor, qd: torch.Tensor, masses: torch.Tensor | None = None) -> DynamicsTerms:
        """M(θ), C(θ, θ̇), G(θ) in one kinematics pass.

        Args:
            q: joint angles (B, n) rad.
            qd: joint velocities (B, n) rad/s.
            masses: link masses (B, n) or (n,) kg; default: the description's.
        """
        f = self.kinematics.frames(q)
        qd = qd.to(f.origins.dtype)
        B, n = q.shape
        m = self._masses(masses, B)
        com, inertia_kg, jv = self._link_jacobians(f)
        inertia = inertia_kg * m[..., None, None]  # (B, n, 3, 3)
        mask = self.chain_mask
        z = f.axes  # (B, n, 3)
        zq = z * qd[..., None]  # z_j θ̇_j
        omega = torch.cumsum(zq, 1)  # link angular velocities (B, n, 3)
        # Ω_j × z_j: joint axes rotate with their link.
        zdot_q = torch.linalg.cross(omega, z) * qd[..., None]
        alpha_bias = torch.cumsum(zdot_q, 1)  # J̇_ω θ̇ per link (B, n, 3)
        v_com = (jv * qd[:, None, :, None]).sum(2)  # (B, n, 3)
        # velocity of each joint origin: origin j is fixed in link j-1 (origin 0 is fixed)
        jp = torch.linalg.cross(z[:, None].expand(-1, n, -1, -1), f.origins[:, :, None] - f.origins[:, None])
        jp = jp * torch.tril(torch.ones(n, n, dtype=q.dtype, device=q.device), -1)[..., None]
        v_org = (jp * qd[:, None, :, None]).sum(2)  # (B, n, 3)
        rel = com[:, :, None] - f.origins[:, None]  # c_i - p_j (B, n_i, n_j, 3)
        dv = v_com[:, :, None] - v_org[:, None]  # v_ci - v_pj
        a_bias = (
            torch.linalg.cross(zdot_q[:, None].expand(-1, n, -1, -1), rel)
            + torch.linalg.cross(zq[:, None].expand(-1, n, -1, -1), dv)
        ) * mask[..., None]
        a_bias = a_bias.sum(2)  # J̇_v θ̇ (B, n, 3)
        I_omega = mv(inertia, omega)
        moment = mv(inertia, alpha_bias) + torch.linalg.cross(omega, I_omega)
        mass_w = m[..., None, None]
        # J_vᵢᵀ x_i summed over links: (jv * x[:, :, None]).sum((1, 3))
        coriolis = (jv * (mass_w * a_bias[:, :, None])).sum((1, 3)) + (
            z[:, None] * moment[:, :, None] * mask[..., None]
        ).sum((1, 3))
        gravity = -(jv * (mass_w * self.gravity_vector)).sum((1, 3))
        jv_flat = jv.permute(0, 2, 1, 3).reshape(B, n, n * 3)
        jv_m_flat = (jv * m[..., None, None]).permute(0, 2, 1, 3).reshape(B, n, n * 3)
        M_lin = mm(jv_m_flat, jv_flat.transpose(1, 2))
        jw = z[:, None] * mask[..., None]  # (B, n_link, n_joint, 3)
        Ijw = mv(inertia[:, :, None], jw)  # (B, n_link, n_joint, 3)
        jw_flat = jw.permute(0, 2, 1, 3).reshape(B, n, n * 3)
        Ijw_flat = Ijw.permute(0, 2, 1, 3).reshape(B, n, n * 3)
        M = M_lin + mm(jw_flat, Ijw_flat.transpose(1, 2))
        return DynamicsTerms(M, coriolis, gravity)

    def mass_matrix(self, q: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """Joint-space inertia matrix M(θ) (B, n, n), kg m²."""
        return self.terms(q, torch.zeros_like(q), masses).mass_matrix

    def coriolis(self, q: torch.Tensor, qd: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """Coriolis and centrifugal torques C(θ, θ̇) (B, n), N m."""
        return self.terms(q, qd, masses).coriolis

    def gravity(self, q: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """Gravity torques G(θ) = ∂U/∂θ (B, n), N m."""
        return self.terms(q, torch.zeros_like(q), masses).gravity

    def potential_energy(self, q: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """U(θ) = −Σ m_i gᵀ c_i (B,), J."""
        f = self.kinematics.frames(q)
        com = f.origins + mv(f.rotations, self.com_local)
        m = self._masses(masses, q.shape[0])
        return -(m * (com * self.gravity_vector).sum(-1)).sum(-1)

    def kinetic_energy(self, q: torch.Tensor, qd: torch.Tensor, masses: torch.Tensor | None = None) -> torch.Tensor:
        """½ θ̇ᵀ M(θ) θ̇ (B,), J."""
        M = self.mass_matrix(q, masses)
        qd = qd.to(M.dtype)
        return 0.5 * (qd[:, None, :] @ M @ qd[:, :, None])[:, 0, 0]
