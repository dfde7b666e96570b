"""Batched forward kinematics of a serial revolute chain built from its description.

A fast path for the chains nnmpc uses: all joint rotations are formed at once (Rodrigues), then
composed along the chain with ``n`` small batched matmuls. It is verified against
pytorch-kinematics' generic ``forward_kinematics`` in ``tests/test_kinematics.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from nnmpc.robot._linalg import mm, mv
from nnmpc.robot.collision import CapsuleSet, chain_capsules
from nnmpc.robot.description import SerialChainDescription


class ChainFrames(NamedTuple):
    """World-frame quantities of every joint of a chain at a batch of configurations.

    rotations: (B, n, 3, 3) orientation of each joint frame (= its child link frame).
    origins: (B, n, 3) joint origins in m.
    axes: (B, n, 3) unit joint axes in world coordinates.
    ee: (B, 3) end-effector position in m.
    """

    rotations: torch.Tensor
    origins: torch.Tensor
    axes: torch.Tensor
    ee: torch.Tensor


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(…, 3) → (…, 3, 3) cross-product matrix."""
    z = torch.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return torch.stack(
        [torch.stack([z, -w, y], -1), torch.stack([w, z, -x], -1), torch.stack([-y, x, z], -1)], -2
    )


class SerialChainKinematics(nn.Module):
    """Forward kinematics for joint angles ``q`` of shape (B, n) in rad, and the collision capsules.

    Args:
        description: the parsed chain (single source of the geometry).
        capsules: the collision capsules (:class:`~nnmpc.robot.collision.CapsuleSet`), or a radius
            in m for one capsule per link from joint origin to joint origin (docs/model.md#frames: 0.03).

    Buffers follow ``.to(device, dtype)``; inputs are cast to the buffers' dtype. Capsule
    buffers: ``capsule_points`` (C, 2, 3) m in link frames, ``capsule_radii`` (C,) m,
    ``capsule_links`` (C,) long (0-based link of each capsule).
    """

    base_rot: torch.Tensor
    base_pos: torch.Tensor
    origin_rot: torch.Tensor
    origin_pos: torch.Tensor
    axes_local: torch.Tensor
    axis_skew: torch.Tensor
    axis_outer: torch.Tensor
    tool_pos: torch.Tensor
    capsule_points: torch.Tensor
    capsule_radii: torch.Tensor
    capsule_links: torch.Tensor

    def __init__(self, description: SerialChainDescription, capsules: CapsuleSet | float = 0.03):
        super().__init__()
        if not isinstance(capsules, CapsuleSet):
            capsules = chain_capsules(description, float(capsules))
        self.description = description
        self.n_joints = description.n_joints
        self.capsules = capsules
        d = description
        self.register_buffer("base_rot", d.base[:3, :3].clone())
        self.register_buffer("base_pos", d.base[:3, 3].clone())
        self.register_buffer("origin_rot", d.joint_origins[:, :3, :3].clone())
        self.register_buffer("origin_pos", d.joint_origins[:, :3, 3].clone())
        self.register_buffer("axes_local", d.axes.clone())
        self.register_buffer("axis_skew", _skew(d.axes))
        self.register_buffer("axis_outer", d.axes[:, :, None] * d.axes[:, None, :])
        self.register_buffer("tool_pos", d.tool[:3, 3].clone())
        f64 = torch.float64
        self.register_buffer("capsule_points", torch.tensor(capsules.points, dtype=f64).reshape(-1, 2, 3))
        self.register_buffer("capsule_radii", torch.tensor(capsules.radii, dtype=f64).reshape(-1))
        self.register_buffer("capsule_links", torch.tensor(capsules.links, dtype=torch.long).reshape(-1))
        # one capsule per link in link order: the frames need no gather
        self._one_per_link = list(capsules.links) == list(range(self.n_joints))

    def frames(self, q: torch.Tensor) -> ChainFrames:
        """All joint frames at configurations ``q`` (B, n) rad → :class:`ChainFrames`."""
        if q.dim() != 2 or q.shape[-1] != self.n_joints:
            raise ValueError(f"q: expected shape (B, {self.n_joints}), got {tuple(q.shape)}")
        q = q.to(self.origin_rot.dtype)
        c = torch.cos(q)[..., None, None]
        s = torch.sin(q)[..., None, None]
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        # Rodrigues: R = cos I + sin K + (1 - cos) a aᵀ, then the fixed joint offset.
        joint_rot = c * eye + s * self.axis_skew + (1.0 - c) * self.axis_outer
        local_rot = mm(self.origin_rot, joint_rot)  # (B, n, 3, 3)
        rot = self.base_rot
        pos = self.base_pos
        rots, poss = [], []
        for j in range(self.n_joints):
            pos = pos + mv(rot, self.origin_pos[j])
            rot = mm(rot, local_rot[:, j])
            rots.append(rot)
            poss.append(pos.expand(q.shape[0], 3) if pos.dim() == 1 else pos)
        rotations = torch.stack(rots, 1)
        origins = torch.stack(poss, 1)
        axes = mv(rotations, self.axes_local)
        ee = origins[:, -1] + mv(rotations[:, -1], self.tool_pos)
        return ChainFrames(rotations, origins, axes, ee)

    def ee_position(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector position (B, 3) in m for joint angles (B, n) rad (eq. [1] for the paper arm)."""
        return self.frames(q).ee

    @property
    def n_capsules(self) -> int:
        return int(self.capsule_links.shape[0])

    def capsule_segments(self, q: torch.Tensor, frames: ChainFrames | None = None) -> torch.Tensor:
        """Capsule end points (B, C, 2, 3) in m, world frame, for joint angles (B, n) rad; radii in
        ``capsule_radii`` (C,), links in ``capsule_links`` (C,). ``frames`` (from :meth:`frames`
        at the same ``q``) saves recomputing them."""
        f = self.frames(q) if frames is None else frames
        if self._one_per_link:
            rot, org = f.rotations, f.origins
        else:
            rot, org = f.rotations[:, self.capsule_links], f.origins[:, self.capsule_links]
        # R p + o for both end points: (B, C, 3, 3) @ (C, 3, 2) -> (B, C, 3, 2)
        pts = mm(rot, self.capsule_points.transpose(-1, -2)).transpose(-1, -2)
        return pts + org[:, :, None]

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        return self.ee_position(q)
