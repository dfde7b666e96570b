"""The world: the plant (the "real" robots) and their scenarios, on the experiment side.

It produces what the sensors report (:class:`~nnmpc.controller.Measurement`), applies the
scenarios' events to the plant (mass changes, motor gain loss, obstacles appearing, dropouts) and
computes the true clearance of docs/model.md#metrics at every RK4 node from the plant's state, which the
controller never sees. B robots, each with its own scenario (a campaign's draws; the same
structure: boxes, spheres and the kind of reference).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from nnmpc.controller import Measurement
from nnmpc.errors import ConfigError
from nnmpc.geometry import link_obstacle_distances
from nnmpc.mpc.task import FAR_AWAY, ControlTask
from nnmpc.robot import Plant
from nnmpc.robot.arm import ActuatedArm
from nnmpc.scenarios import Scenario, families

__all__ = ["References", "World", "control_task", "plant_options", "sphere_centers"]


def _structure(s: Scenario) -> tuple:
    return (s.reference_kind, len(s.box_list), len(s.sphere_list), s.target_is_moving_object)


def _reference_key(s: Scenario) -> object:
    """Scenarios with equal keys have the same reference path (a campaign's robots usually share
    theirs): it is computed once for them."""
    if s.reference_kind == "point":
        return ("point", s.point.tobytes())
    if s.reference_kind == "rectangle":
        return ("rectangle", s.corners.tobytes(), s.hold, s.speed, s.laps)
    return ("motion", id(s))


class References:
    """The references of B scenarios at times (P,) s: (B, P, 3) m, each distinct path computed
    once."""

    def __init__(self, scenarios: Sequence[Scenario]):
        keys = [_reference_key(s) for s in scenarios]
        first = {k: i for i, k in reversed(list(enumerate(keys)))}
        self.unique = [scenarios[i] for i in sorted(set(first.values()))]
        order = {k: j for j, k in enumerate(_reference_key(s) for s in self.unique)}
        self.index = np.array([order[k] for k in keys])

    def __call__(self, times: np.ndarray | float) -> np.ndarray:
        return np.stack([s.reference_at(times) for s in self.unique])[self.index]


def sphere_centers(scenarios: Sequence[Scenario], times: np.ndarray) -> np.ndarray:
    """True sphere centres (B, P, S, 3) m of B scenarios at times (P,) s; NaN for a sphere that
    has not appeared yet (each sphere's motion is evaluated for all P times at once)."""
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    n_s = len(scenarios[0].sphere_list)
    out = np.full((len(scenarios), times.size, n_s, 3), np.nan)
    for i in range(n_s):
        spheres = [s.sphere_list[i] for s in scenarios]
        kind = type(spheres[0].motion)
        if len(spheres) > 1 and all(type(sph.motion) is kind for sph in spheres):
            # one batched call for the B robots' motions of one class (their times are the same)
            pos = kind.positions([sph.motion for sph in spheres], times)  # (B, P, 3)
            appear = np.array([sph.appear_at for sph in spheres])
            out[:, :, i] = np.where((times[None, :] >= appear[:, None])[..., None], pos, np.nan)
            continue
        for b, sph in enumerate(spheres):
            here = times >= sph.appear_at
            if here.any():
                out[b, here, i] = sph.position(times[here])
    return out


def plant_options(plant: Mapping[str, Any], seed: int, robots: Sequence[int],
                  drawn: list[dict[str, float]] | None = None) -> list[dict[str, Any]] | None:
    """Each robot's ``plant.mujoco`` values (the MuJoCo backend's options and mismatch knobs), every
    distribution in them drawn per robot from (seed, robot) as a scenario's are
    (:mod:`nnmpc.scenarios.families`, keys ``plant.mujoco.<option>``); None without the block or
    for another backend. ``drawn``, if given, gets each robot's drawn values by key.

    Raises:
        ConfigError: a malformed distribution, naming its key.
    """
    node = plant.get("mujoco") if str(plant.get("backend", "auto")) == "mujoco" else None
    if node is None:
        return None
    node = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    errors = families.check(node, "plant.mujoco")
    if errors:
        raise ConfigError("; ".join(errors))
    out = [families.draw(node, seed, int(r), "plant.mujoco") for r in robots]
    if drawn is not None:
        drawn.extend(d for _, d in out)
    return [o for o, _ in out]


def control_task(scenarios: Sequence[Scenario], sample_time: float, dtype: torch.dtype = torch.float64,
                 device: torch.device | str | None = None) -> ControlTask:
    """What the controller of B robots is told about their tasks: the reference path (or which
    forecast object is the target), the static boxes and the sphere radii (per robot when they
    differ), the tensors on ``device`` (default: the CPU)."""
    first = scenarios[0]
    target = first.n_objects - 1 if first.target_is_moving_object else None

    reference: Callable[[np.ndarray], np.ndarray] | None = None
    if target is None:
        reference = first.reference_at if len(scenarios) == 1 else References(scenarios)
    boxes = [s.box_arrays() for s in scenarios]
    box_c = box_h = radii = None
    if len(boxes[0][0]):
        box_c = torch.as_tensor(np.stack([b[0] for b in boxes]), dtype=dtype)  # (B, K, 3)
        halves = np.stack([b[1] for b in boxes])
        box_h = torch.as_tensor(halves[0] if np.all(halves == halves[0]) else halves, dtype=dtype)
        if np.all(box_c.numpy() == box_c[0].numpy()):
            box_c = box_c[:1]
    if first.sphere_list:
        r = np.stack([s.sphere_radii() for s in scenarios])
        radii = torch.as_tensor(r[0] if np.all(r == r[0]) else r, dtype=dtype)
    def to(x: torch.Tensor | None) -> torch.Tensor | None:
        return None if x is None or device is None else x.to(device)

    if device is not None and torch.device(device).type != "cpu":
        box_c, box_h, radii = to(box_c), to(box_h), to(radii)
        if reference is not None:  # desired points arrive as tensors on the device
            reference = _on_device(reference, torch.device(device))
    return ControlTask(sample_time, reference, target, box_c, box_h, radii)


def _on_device(reference: Callable[[np.ndarray], np.ndarray], device: torch.device
               ) -> Callable[[np.ndarray], np.ndarray]:
    """The reference with its points (..., 3) m as a tensor on ``device``."""

    def on_device(times: np.ndarray) -> np.ndarray:
        return torch.as_tensor(reference(times), device=device)  # type: ignore[return-value]

    return on_device


class World:
    """B plants and their scenarios.

    Args:
        robot: the nominal robot (the plant copies it and owns the true state and parameters).
        scenarios: one per robot (B ≥ 1), of the same structure.
        sample_time: T, s. substeps: RK4 steps per period. compile_plant: ``torch.compile`` the
        plant's RK4 step. backend: the plant's rigid-body backend (``auto``, ``torch``,
        ``pinocchio``, ``mujoco``). device: where the measurements go (the controller's device); the
        plants and the true clearance stay on the CPU. joint_stops: the plants' hard joint stops
        (``plant.joint_stops``). Each plant instance differs from ``robot`` as its scenario's
        ``mismatch`` says (the controller's models are not told). plant_options: the backend's
        options per robot (:func:`plant_options`). A backend that simulates the obstacles itself
        (``set_obstacles``, MuJoCo) is told them here; its per-period contacts are :attr:`contacts`.
    """

    def __init__(self, robot: ActuatedArm, scenarios: Sequence[Scenario], sample_time: float, substeps: int,
                 compile_plant: bool = False, backend: str = "auto", device: torch.device | str = "cpu",
                 joint_stops: bool = True, plant_options: Sequence[Mapping[str, Any]] | None = None):
        if not scenarios:
            raise ValueError("world: needs at least one scenario")
        kinds = {_structure(s) for s in scenarios}
        if len(kinds) != 1:
            raise ValueError(f"world: the robots' scenarios differ in structure {sorted(kinds)}")
        self.robot = robot
        self.scenarios = list(scenarios)
        self.scenario = self.scenarios[0]
        self.batch_size = len(self.scenarios)
        self.device = torch.device(device)
        theta0 = torch.tensor([list(s.theta0) for s in self.scenarios], dtype=torch.float64)
        self.plant = Plant(robot, sample_time=sample_time, substeps=substeps, batch_size=self.batch_size,
                           theta0=theta0, compile=compile_plant, backend=backend, joint_stops=joint_stops,
                           backend_options=plant_options)
        for b, s in enumerate(self.scenarios):
            if not s.plant_mismatch.is_nominal:
                self.plant.set_mismatch(s.plant_mismatch, instances=[b])
        self.kin = robot.kinematics
        self.references = References(self.scenarios)
        task = control_task(self.scenarios, sample_time)
        self.box_c, self.box_h, self.radii = task.box_centers, task.box_half_extents, task.sphere_radii
        scene = getattr(self.plant.backend, "set_obstacles", None)
        if scene is not None:
            boxes = [s.box_arrays() for s in self.scenarios]
            scene(np.stack([b[0] for b in boxes]), np.stack([b[1] for b in boxes]),
                  np.stack([s.sphere_radii() for s in self.scenarios]),
                  sphere_centers=lambda times: sphere_centers(self.scenarios, times), clock=lambda: self.plant.time)
        n = self.batch_size
        self.mass_applied = [False] * n
        self.gain_applied = [False] * n
        self.pickup_applied = [False] * n
        self._appeared = [[sph.appear_at <= 0.0 for sph in s.sphere_list] for s in self.scenarios]
        self._dropout = [False] * n

    @property
    def contacts(self) -> dict[str, np.ndarray] | None:
        """The last period's contacts per robot when the plant simulates them (MuJoCo): ``obstacle``
        (B,) bool, ``force`` (B,) N (peak arm–obstacle contact force), ``self`` (B,) bool, ``point``
        (B, 3) m (NaN without a contact); None for a plant without contacts."""
        return getattr(self.plant.backend, "contacts", None) or None

    @property
    def t(self) -> float:
        return self.plant.time

    def apply_events(self) -> list[tuple[int, str]]:
        """Robot changes due at the current time: (robot, text) for each."""
        events: list[tuple[int, str]] = []
        t = self.t
        for b, sc in enumerate(self.scenarios):
            if sc.mass_event is not None and not self.mass_applied[b] and t >= sc.mass_event.time - 1e-9:
                j = sc.mass_event.link
                new = float(self.plant.link_masses[b, j - 1]) + sc.mass_event.delta
                self.plant.set_link_mass(j, new, instances=[b])
                self.mass_applied[b] = True
                events.append((b, f"link {j} mass changed to {new:.3f} kg"))
            pickup = sc.plant_mismatch.pickup
            if pickup is not None and not self.pickup_applied[b] and t >= pickup.time - 1e-9:
                total = float(self.plant.payload[b]) + pickup.mass
                self.plant.set_payload(total, instances=[b])
                self.pickup_applied[b] = True
                events.append((b, f"payload of {pickup.mass:.3f} kg picked up (end-effector load now {total:.3f} kg)"))
            gl = sc.fault.motor_gain_loss
            if gl is not None and not self.gain_applied[b] and t >= float(gl["time"]) - 1e-9:
                factor = float(gl.get("factor", 0.5))
                self.plant.set_motor_gain(int(gl["joint"]), factor, instances=[b])
                self.gain_applied[b] = True
                events.append((b, f"motor {int(gl['joint'])} gain scaled by {factor}"))
            for i, sph in enumerate(sc.sphere_list):
                if not self._appeared[b][i] and t >= sph.appear_at - 1e-9:
                    self._appeared[b][i] = True
                    events.append((b, f"obstacle {sph.name} appeared"))
            dropout = any(a <= t < e for a, e in sc.fault.obstacle_dropout)
            if dropout != self._dropout[b]:
                self._dropout[b] = dropout
                events.append((b, "obstacle measurements lost: forecasters coasting" if dropout
                               else "obstacle measurements back"))
        return events

    def measure(self) -> Measurement:
        """What the sensors report now: joint angles (B, n) and object positions (B, n_obj, 3)."""
        t = self.t
        theta = self.plant.theta.numpy()
        rows = [s.measure_joints(theta[b : b + 1], t)[0] for b, s in enumerate(self.scenarios)]
        objects = None
        if self.scenario.n_objects:
            objects = torch.as_tensor(np.stack([s.measure_objects(t) for s in self.scenarios]), device=self.device)
        return Measurement(t, torch.as_tensor(np.stack(rows), device=self.device), objects)

    def solver_faults(self) -> torch.Tensor:
        """(B,) bool: the robots whose NMPC problem is to be poisoned now (fault injection)."""
        return torch.tensor([s.solver_fault(self.t) for s in self.scenarios], device=self.device)

    def true_clearance(self, thetas: torch.Tensor, times: np.ndarray) -> torch.Tensor:
        """Smallest surface distance between each plant's capsules and its obstacles over the
        configurations thetas (B, P, n) at times (P,) s: (B,) m, +inf with no obstacles."""
        b, p, n = thetas.shape
        if self.box_c is None and self.radii is None:
            return torch.full((b,), math.inf, dtype=torch.float64)
        with torch.no_grad():
            seg = self.kin.capsule_segments(thetas.reshape(b * p, n))
            centers = radii = None
            if self.radii is not None:
                c = sphere_centers(self.scenarios, times)  # (B, P, S, 3)
                centers = torch.as_tensor(np.nan_to_num(c, nan=FAR_AWAY)).reshape(b * p, -1, 3)
                radii = self.radii if self.radii.dim() == 1 else self.radii.repeat_interleave(p, 0)
            box_c = box_h = None
            if self.box_c is not None:
                box_c = self.box_c.expand(b, -1, -1).repeat_interleave(p, 0)
                box_h = self.box_h if self.box_h is not None and self.box_h.dim() == 2 else (
                    None if self.box_h is None else self.box_h.repeat_interleave(p, 0))
            d = link_obstacle_distances(seg, self.kin.capsule_radii, centers, radii, box_c, box_h)
        return d.reshape(b, -1).amin(-1)

    def link_distances(self, theta: torch.Tensor, t: float) -> np.ndarray:
        """Signed distances (B, C, S + K) m between each plant's C capsules at joint angles θ
        (B, n) rad and its obstacles at time t s: the spheres first (one not there yet is far
        away), then the boxes; (B, C, 0) without obstacles. The true clearance is their minimum."""
        b = theta.shape[0]
        with torch.no_grad():
            seg = self.kin.capsule_segments(theta)
            if self.box_c is None and self.radii is None:
                return np.zeros((b, seg.shape[1], 0))
            centers = None
            if self.radii is not None:
                pos = sphere_centers(self.scenarios, np.array([t]))[:, 0]
                centers = torch.as_tensor(np.nan_to_num(pos, nan=FAR_AWAY))
            d = link_obstacle_distances(seg, self.kin.capsule_radii, centers, self.radii,
                                        None if self.box_c is None else self.box_c.expand(b, -1, -1), self.box_h)
        return d.numpy()

    def step(self, u: torch.Tensor) -> torch.Tensor:
        """Apply the inputs u (B, n) (on any device) for one period; returns the true clearance
        (B,) m over its RK4 nodes."""
        t_start = self.t
        self.plant.step(u.detach().to("cpu", torch.float64))
        nodes = self.plant.substep_theta  # (B, substeps + 1, n)
        times = t_start + np.linspace(0.0, self.plant.sample_time, nodes.shape[1])
        return self.true_clearance(nodes, times)

    def reference_at(self, t: float | np.ndarray) -> np.ndarray:
        """Every robot's desired point (or true target) (B, 3) at t s, or (B, P, 3) at times (P,)."""
        return self.references(t)

    def objects_truth(self, t: float | np.ndarray) -> np.ndarray:
        """True positions of the forecast objects (B, n_obj, 3) m at t s, or (B, P, n_obj, 3) at
        times (P,): the spheres, then the target."""
        times = np.asarray(t, dtype=np.float64)
        pos = sphere_centers(self.scenarios, times.reshape(-1))
        if self.scenario.target_is_moving_object:
            pos = np.concatenate([pos, self.references(times.reshape(-1))[:, :, None]], 2)
        return pos[:, 0] if times.ndim == 0 else pos
