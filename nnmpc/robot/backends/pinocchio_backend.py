"""RK4 of pinocchio's forward dynamics (articulated-body algorithm), one model per instance.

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
    """RK4 under zero-order hold with ``pin.aba``, float64 on the CPU: the instances' RK4 stages
    as (B, n) arrays, one ``pin.aba`` per instance and stage on that instance's own model."""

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
        self._others: list[list] = []  # instances 1, 2, ...: [model, data, (masses, payload)]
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
        self._body = self._put_masses(self.model, self._body, masses, payload)

    def _put_masses(self, model, body: tuple[np.ndarray, float], masses: np.ndarray,
                    payload: float) -> tuple[np.ndarray, float]:
        """:meth:`set_masses` on ``model``, whose current masses and payload are ``body``;
        returns the new ``body``."""
        old_masses, old_payload = body
        n = masses.shape[0]
        for j in np.flatnonzero(masses != old_masses):
            if int(j) != n - 1:
                model.inertias[int(j) + 1] = self._link_inertia(int(j), float(masses[j]))
        if masses[n - 1] != old_masses[n - 1] or payload != old_payload:
            last = self._link_inertia(n - 1, float(masses[n - 1]))
            if payload != 0.0:
                last = last + self._pin.Inertia(float(payload), self.tool_point.copy(), np.zeros((3, 3)))
            model.inertias[n] = last
        return masses.copy(), float(payload)

    def _instances(self, batch: int, mass: np.ndarray, payload: np.ndarray, arm: np.ndarray) -> list:
        """One (model, data) per instance, with its masses, payload and armature: instance 0 is
        :attr:`model`, the others copies kept between calls (so that a robot's model changes
        only when its own parameters do)."""
        while len(self._others) < batch - 1:
            model = self._pin.Model(self.model)
            self._others.append([model, model.createData(), (self._body[0].copy(), self._body[1])])
        out = []
        for b in range(batch):
            if b == 0:
                self.set_masses(mass[0], float(payload[0]))
                model, data = self.model, self.data
            else:
                entry = self._others[b - 1]
                entry[2] = self._put_masses(entry[0], entry[2], mass[b], float(payload[b]))
                model, data = entry[0], entry[1]
            model.armature = arm[b].copy()
            out.append((model, data))
        return out

    def advance(self, q: torch.Tensor, qd: torch.Tensor, u: torch.Tensor, params: PlantParameters,
                h: float, substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """RK4 of every instance over one period: the instances' states and torques as (B, n)
        arrays (elementwise the same arithmetic as one instance alone), ``pin.aba`` per instance."""
        aba = self._pin.aba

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
        instances = self._instances(B, mass, payload, arm)
        coulomb_rows = np.flatnonzero(np.any(coul != 0, axis=1))
        all_coulomb = coulomb_rows.size == B

        def acc(x: np.ndarray, v: np.ndarray) -> np.ndarray:
            tau = drive - lin * v
            if all_coulomb:
                tau = tau - coul * np.tanh(v / s)
            elif coulomb_rows.size:
                tau[coulomb_rows] = tau[coulomb_rows] - coul[coulomb_rows] * np.tanh(v[coulomb_rows] / s)
            out = np.empty((B, n))
            for b, (model, data) in enumerate(instances):
                tb = tau[b] + gravity(nominal, nominal_data, x[b]) if compensation else tau[b]
                out[b] = aba(model, data, x[b], v[b], tb)
            return out

        nodes = np.empty((B, substeps + 1, n))
        h2, h6 = 0.5 * h, h / 6.0
        x, v = Q.copy(), V.copy()
        nodes[:, 0] = x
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
            nodes[:, k + 1] = x
        q_out, v_out = x, v

        def back(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(x).to(dtype=q.dtype, device=q.device)

        return back(q_out), back(v_out), back(nodes)
