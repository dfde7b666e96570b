"""RK4 of pinocchio's forward dynamics (articulated-body algorithm), one instance at a time.

The pinocchio model is built from the robot's :class:`~nnmpc.robot.description.SerialChainDescription`
(the same lumped links, joint placements and axes as the torch dynamics; no second URDF parse),
with the actuator's reflected rotor inertia as ``model.armature``. The joint torque is the
actuator's and the friction's, k ⊙ g ⊙ u − b ⊙ θ̇ − D(θ̇) (:mod:`nnmpc.robot.actuators.base`),
plus G(θ) of a model with the nominal masses for an actuator with ``gravity_compensation``,
so ``pin.aba`` returns the same θ̈ as :meth:`ActuatedArm.joint_acceleration`, in float64.
Per-instance link masses scale each body's mass and inertia (uniform density), as the torch
dynamics do.
"""

from __future__ import annotations

import numpy as np
import torch

from nnmpc.robot.arm import ActuatedArm


def _joint_model(pin, axis: np.ndarray):
    for k, jm in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        if np.array_equal(axis, np.eye(3)[k]):
            return jm()
    return pin.JointModelRevoluteUnaligned(axis)


def build_pinocchio_model(robot: ActuatedArm):
    """A ``pinocchio.Model`` of the arm: one revolute joint per chain joint, the lumped link
    inertias, gravity −g e_z, ``armature`` = the actuator's reflected rotor inertia."""
    import pinocchio as pin

    d = robot.description
    model = pin.Model()
    model.name = d.name
    parent = 0
    for j in range(d.n_joints):
        T = (d.base @ d.joint_origins[0] if j == 0 else d.joint_origins[j]).numpy()
        placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        jid = model.addJoint(parent, _joint_model(pin, d.axes[j].numpy()), placement, d.joint_names[j])
        m = float(robot.link_masses[j])
        model.inertias[jid] = pin.Inertia(m, d.coms[j].numpy().copy(), _inertia(robot, j, m))
        parent = jid
    model.armature = robot.actuator.armature.detach().cpu().numpy().astype(np.float64).copy()
    model.gravity = pin.Motion(np.array([0.0, 0.0, -robot.gravity, 0.0, 0.0, 0.0]))
    return model


def _inertia(robot: ActuatedArm, j: int, mass: float) -> np.ndarray:
    """Link j's inertia about its COM at ``mass`` kg: the description's, scaled by mass / nominal."""
    d = robot.description
    nominal = float(d.masses[j])
    if nominal <= 0:
        return np.zeros((3, 3))
    return d.inertias[j].numpy() * (mass / nominal)


class PinocchioBackend:
    """RK4 under zero-order hold with ``pin.aba``, float64, looping over instances (CPU)."""

    name = "pinocchio"

    def __init__(self, robot: ActuatedArm):
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.model = build_pinocchio_model(robot)
        self.data = self.model.createData()
        a, f = robot.actuator, robot.friction

        def np64(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy().astype(np.float64)

        self.input_gain = np64(a.input_gain)
        self.linear_damping = np64(a.damping) + np64(f.viscous)
        self.coulomb = np64(f.coulomb)
        self.smoothing = float(f.smoothing)
        self._masses = np64(robot.link_masses).copy()
        # the robot's own gravity compensation uses the nominal masses (a separate, unchanged model)
        self.compensation = bool(getattr(a, "gravity_compensation", False))
        self.nominal = build_pinocchio_model(robot) if self.compensation else None
        self.nominal_data = self.nominal.createData() if self.nominal is not None else None

    def set_masses(self, masses: np.ndarray) -> None:
        """Put per-link masses (n,) kg into the model (inertias scale with them)."""
        pin = self._pin
        for j in np.flatnonzero(masses != self._masses):
            m = float(masses[j])
            com = self.robot.description.coms[j].numpy().copy()
            self.model.inertias[int(j) + 1] = pin.Inertia(m, com, _inertia(self.robot, int(j), m))
        self._masses = masses.copy()

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, masses: torch.Tensor,
                gain: torch.Tensor, h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        aba, model, data = self._pin.aba, self.model, self.data
        Q, V = q.detach().cpu().numpy().astype(np.float64), qd.detach().cpu().numpy().astype(np.float64)
        drive = self.input_gain * gain.detach().cpu().numpy() * u.detach().cpu().numpy()
        mass = masses.detach().cpu().numpy().astype(np.float64)
        lin, coul, s = self.linear_damping, self.coulomb, self.smoothing
        use_coulomb = bool(np.any(coul != 0))
        compensation, nominal, nominal_data = self.compensation, self.nominal, self.nominal_data
        gravity = self._pin.computeGeneralizedGravity
        B = Q.shape[0]
        nodes = np.empty((B, substeps + 1, Q.shape[1]))
        h2, h6 = 0.5 * h, h / 6.0
        q_out, v_out = np.empty_like(Q), np.empty_like(V)
        for b in range(B):
            self.set_masses(mass[b])
            tau0 = drive[b]

            def acc(x, v, tau0=tau0):
                tau = tau0 - lin * v
                if use_coulomb:
                    tau = tau - coul * np.tanh(v / s)
                if compensation:
                    tau = tau + gravity(nominal, nominal_data, x)
                return aba(model, data, x, v, tau).copy()

            x, v = Q[b].copy(), V[b].copy()
            nodes[b, 0] = x
            for k in range(substeps):
                a1 = acc(x, v)
                v2 = v + h2 * a1
                a2 = acc(x + h2 * v, v2)
                v3 = v + h2 * a2
                a3 = acc(x + h2 * v2, v3)
                v4 = v + h * a3
                a4 = acc(x + h * v3, v4)
                x = x + h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
                v = v + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                nodes[b, k + 1] = x
            q_out[b], v_out[b] = x, v

        def back(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(x).to(dtype=q.dtype, device=q.device)

        return back(q_out), back(v_out), back(nodes)
