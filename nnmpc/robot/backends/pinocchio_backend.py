"""RK4 of pinocchio's forward dynamics (articulated-body algorithm), one instance at a time.

The pinocchio model is built from the robot's :class:`~nnmpc.robot.description.SerialChainDescription`
(the same lumped links, joint placements and axes as the torch dynamics; no second URDF parse),
with the actuator's reflected rotor inertia as ``model.armature``. The joint torque is the
actuator's and the friction's, k ⊙ g ⊙ u − b ⊙ θ̇ − D(θ̇) (:mod:`nnmpc.robot.actuators.base`),
plus G(θ) of a model with the nominal masses for an actuator with ``gravity_compensation``,
so ``pin.aba`` returns the same θ̈ as :meth:`ActuatedArm.joint_acceleration`, in float64.
Per-instance link masses scale each body's mass and inertia (uniform density), as the torch
dynamics do. A payload at the end effector is a point inertia added to the last body (pinocchio's
sum of inertias: mass, COM and parallel-axis inertia combined), friction and armature take the
per-instance factors, and the joint stops are applied after every RK4 step exactly as
:class:`~nnmpc.robot.backends.JointStops` does.
"""

from __future__ import annotations

import numpy as np
import torch

from nnmpc.robot.arm import ActuatedArm
from nnmpc.robot.backends import PlantParameters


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
        self.damping = np64(a.damping)
        self.viscous = np64(f.viscous)
        self.coulomb = np64(f.coulomb)
        self.armature = np64(a.armature)
        self.smoothing = float(f.smoothing)
        self.tool_point = np64(robot.description.tool[:3, 3]).copy()
        self._body = (np64(robot.link_masses).copy(), 0.0)
        # the robot's own gravity compensation uses the nominal masses (a separate, unchanged model)
        self.compensation = bool(getattr(a, "gravity_compensation", False))
        self.nominal = build_pinocchio_model(robot) if self.compensation else None
        self.nominal_data = self.nominal.createData() if self.nominal is not None else None

    def _link_inertia(self, j: int, mass: float):
        com = self.robot.description.coms[j].numpy().copy()
        return self._pin.Inertia(mass, com, _inertia(self.robot, j, mass))

    def set_masses(self, masses: np.ndarray, payload: float = 0.0) -> None:
        """Put per-link masses (n,) kg into the model (inertias scale with them) and a point mass
        ``payload`` kg at the end effector (added to the last body's inertia)."""
        old_masses, old_payload = self._body
        n = masses.shape[0]
        for j in np.flatnonzero(masses != old_masses):
            if int(j) != n - 1:
                self.model.inertias[int(j) + 1] = self._link_inertia(int(j), float(masses[j]))
        if masses[n - 1] != old_masses[n - 1] or payload != old_payload:
            last = self._link_inertia(n - 1, float(masses[n - 1]))
            if payload != 0.0:
                last = last + self._pin.Inertia(float(payload), self.tool_point.copy(), np.zeros((3, 3)))
            self.model.inertias[n] = last
        self._body = (masses.copy(), float(payload))

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, params: PlantParameters,
                h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        aba, model, data = self._pin.aba, self.model, self.data

        def np64(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().numpy().astype(np.float64)

        Q, V = np64(q), np64(qd)
        B, n = Q.shape
        drive = self.input_gain * np64(params.gain) * np64(u)
        mass = np64(params.masses)
        ones = np.ones((B, n))
        lin = self.damping + self.viscous * (ones if params.viscous_scale is None else np64(params.viscous_scale))
        coul = np.broadcast_to(self.coulomb, (B, n)) if params.coulomb is None else np64(params.coulomb)
        arm = self.armature * (ones if params.armature_scale is None else np64(params.armature_scale))
        payload = np.zeros(B) if params.payload is None else np64(params.payload)
        stops = params.stops
        lo = hi = None
        if stops is not None:
            lo, hi = np64(stops.lower), np64(stops.upper)
        s = self.smoothing
        compensation, nominal, nominal_data = self.compensation, self.nominal, self.nominal_data
        gravity = self._pin.computeGeneralizedGravity
        nodes = np.empty((B, substeps + 1, n))
        h2, h6 = 0.5 * h, h / 6.0
        q_out, v_out = np.empty_like(Q), np.empty_like(V)
        for b in range(B):
            self.set_masses(mass[b], float(payload[b]))
            model.armature = arm[b].copy()
            tau0, lin_b, coul_b = drive[b], lin[b], coul[b]
            use_coulomb = bool(np.any(coul_b != 0))

            def acc(x, v, tau0=tau0, lin_b=lin_b, coul_b=coul_b, use_coulomb=use_coulomb):
                tau = tau0 - lin_b * v
                if use_coulomb:
                    tau = tau - coul_b * np.tanh(v / s)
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
                if lo is not None and hi is not None:  # JointStops.apply
                    over, under = x > hi, x < lo
                    x = np.where(over, hi, np.where(under, lo, x))
                    v = np.where((over & (v > 0)) | (under & (v < 0)), 0.0, v)
                nodes[b, k + 1] = x
            q_out[b], v_out[b] = x, v

        def back(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(x).to(dtype=q.dtype, device=q.device)

        return back(q_out), back(v_out), back(nodes)
