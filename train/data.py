"""Excitation data of the nominal plant for pretraining (docs/model.md#pretraining).

:func:`collect_trajectories` simulates B trajectories in one batch. Each trajectory and joint has
an amplitude a drawn log-uniformly in ``amplitude`` × u_max (``feedback.amplitude`` × u_max with
``excitation="feedback"``; so slow, NMPC-like motions are as common as fast ones) and one
excitation kind, the pattern p(k):

- ``piecewise``: random levels in ±a held for ``hold`` samples (the random excitation of
  docs/model.md#pretraining); open loop, a new level is flipped in sign when, held at no-load
  speed for its whole hold, it would leave the guard band;
- ``per_sample``: a new uniform random input in ±a every sample (the NMPC re-plans every sample);
- ``random_walk``: p(k+1) = clip(p(k) + a·s·N(0, 1), ±a), s log-uniform in ``walk_step``
  (smooth random input sequences);
- ``bang_bang``: ±a, the sign flipping with probability p per sample, p uniform in
  ``switch_prob`` (saturated, chattering plans);
- ``dither``: a piecewise level plus a uniform per-sample dither of a second amplitude (held
  postures with re-planning on top), clipped to ±u_max.

``excitation="open_loop"`` (the DC-motor arm, docs/model.md#pretraining): u(k) = p(k). A guard
keeps the angles inside the limits: when θ_i(k) + lookahead·Δθ_i(k) leaves the band [lower +
margin, upper − margin], joint i gets a random input of 0.5–1 u_max pushing it back (strong
enough to beat gravity whatever the amplitude).

``excitation="feedback"`` (torque-driven arms): u(k) = clip(G(θ) + (M(θ) + diag(J)) (ω² (r − θ)
+ 2ω (ṙ − θ̇)) + p(k), ±u_max) (without G(θ) for an actuator that compensates gravity itself), a
computed-torque PD (critically damped at ω, decoupled through the nominal robot's M, G and
armature J, see :class:`Feedback`) tracking per-joint references r(k) that move at random speeds
to random goals inside the band and dwell there; a joint whose θ + lookahead·Δθ leaves the band
gets no pattern that sample. This is only how the data are collected (a lab's data-collection
controller); the learned model sees u and θ only.

The ranges of the ``data.*`` keys of ``conf/pretrain.yaml`` are the annotations of
:class:`ExcitationOptions` and :class:`Feedback` (:mod:`nnmpc.params`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, NamedTuple

import torch

from nnmpc.params import Rule, bad, ge, gt, int_ge, interval, is_number, one_of, pair, problems, raise_problems
from nnmpc.predictors.joint_mlp import ALL_INPUTS, PREV_INPUTS, Inputs
from nnmpc.robot import Plant

EXCITATION_KINDS = ("piecewise", "per_sample", "random_walk", "bang_bang", "dither")
"""Input patterns of :func:`collect_trajectories`, per trajectory (see the module docstring)."""

EXCITATIONS = ("auto", "open_loop", "feedback")
"""How the patterns drive the plant (``data.excitation``, see the module docstring)."""


def _kinds_ok(kinds: Any) -> bool:
    """One kind of :data:`EXCITATION_KINDS`, or {kind: share} with shares >= 0 and a positive sum."""
    if isinstance(kinds, str):
        return kinds in EXCITATION_KINDS
    if not isinstance(kinds, Mapping) or any(k not in EXCITATION_KINDS for k in kinds):
        return False
    shares = list(kinds.values())
    return all(is_number(v) and v >= 0 for v in shares) and sum(float(v) for v in shares) > 0


KINDS = Rule(_kinds_ok, f"one of {list(EXCITATION_KINDS)}, or a mapping {{kind: share}} with shares >= 0 "
                        "with a positive sum")
_FRACTION = interval(0, 1, "", hi_open=False)
_PROBABILITY = interval(0, 1, "", lo_open=False, hi_open=False)


def auto_excitation(robot: Any) -> str:
    """``open_loop`` for DC-motor arms (their back-EMF damping bounds the speed, docs/model.md#plant), ``feedback``
    for every other actuator (a torque source: no such damping, and gravity to hold)."""
    return "open_loop" if robot.actuator.constants().get("type") == "dc_motor" else "feedback"


@dataclass(frozen=True)
class Feedback:
    """The data-collection controller of ``excitation="feedback"`` (ranges drawn per trajectory,
    log-uniformly unless said otherwise; the ``data.feedback.*`` keys).

    amplitude: the patterns' amplitude, fractions of u_max (per trajectory and joint).
    speed: the references' speed, fractions of each joint's URDF velocity limit (per trajectory
        and joint; 1 rad/s where the URDF has none).
    bandwidth: ω T of the computed-torque PD (per trajectory): joint-space acceleration
        ω² (r − θ) + 2ω (ṙ − θ̇), times M(θ) + diag(armature).
    dwell: samples a reference rests at each goal before the next (uniform integers).
    spread: rad: θ(0) and the goals are drawn within the robot's start posture (``theta0`` of its
        config) ± spread, inside the band (None: the whole band).
    hold: hold time of the piecewise patterns' levels, samples (None: ``data.hold``).
    """

    amplitude: Annotated[tuple[float, float], pair(_FRACTION, "[lo, hi] with 0 < lo <= hi <= 1 (of u_max)")] = (
        0.002, 0.05)
    speed: Annotated[tuple[float, float], pair(gt(0), "[lo, hi] with 0 < lo <= hi (of the velocity limit)")] = (
        0.02, 0.5)
    bandwidth: Annotated[tuple[float, float], pair(_FRACTION, "[lo, hi] with 0 < lo <= hi <= 1 (omega*T)")] = (
        0.1, 0.5)
    dwell: Annotated[tuple[int, int], pair(int_ge(0), "[lo, hi] integers with 0 <= lo <= hi (samples)")] = (0, 20)
    spread: Annotated[float | None, gt(0, "rad, or null (the whole band)")] = None
    hold: Annotated[tuple[int, int] | None, pair(int_ge(1), "[lo, hi] integers with 1 <= lo <= hi (samples), "
                                                             "or null")] = None


@dataclass(frozen=True)
class ExcitationOptions:
    """How :func:`collect_trajectories` excites the plant (the ``data.*`` keys).

    kinds: one kind for every trajectory, or {kind: share} (contiguous blocks of rows).
    hold: min and max hold time of an input level, in samples (per joint).
    amplitude: range of the open-loop input amplitude, fractions of u_max.
    walk_step, switch_prob: the random-walk step and bang-bang switch probability ranges.
    init_fraction: θ(0) uniform in init_fraction × [lower, upper].
    init_speed: θ̇(0) uniform in ± this fraction of the joint's no-load speed (open loop) or of
        its velocity limit (feedback).
    limit_margin, lookahead: the limit guard (rad, samples).
    excitation: ``open_loop`` or ``feedback`` (``auto``: :func:`auto_excitation`).
    feedback: the feedback controller's ranges (None: :class:`Feedback`'s defaults).
    """

    kinds: Annotated[str | Mapping[str, float], KINDS] = "piecewise"
    hold: Annotated[tuple[int, int], pair(int_ge(1), "[lo, hi] integers with 1 <= lo <= hi (samples)")] = (1, 8)
    amplitude: Annotated[tuple[float, float], pair(_FRACTION, "[lo, hi] with 0 < lo <= hi <= 1 (of u_max)")] = (
        0.1, 1.0)
    walk_step: Annotated[tuple[float, float], pair(gt(0), "[lo, hi] with 0 < lo <= hi")] = (0.05, 0.5)
    switch_prob: Annotated[tuple[float, float], pair(_PROBABILITY, "[lo, hi] with 0 <= lo <= hi <= 1")] = (0.2, 1.0)
    init_fraction: Annotated[float, interval(0, 1, "in [0, 1]", lo_open=False, hi_open=False)] = 0.8
    init_speed: Annotated[float, ge(0)] = 0.3
    limit_margin: Annotated[float, ge(0, "rad")] = 0.35
    lookahead: Annotated[float, ge(0, "samples")] = 4.0
    excitation: Annotated[str, one_of(*EXCITATIONS)] = "open_loop"
    feedback: Feedback | None = None


@dataclass
class Trajectories:
    """Sampled plant data: theta (N, K+1, n) rad at samples 0…K, u (N, K, n) the actuator input
    (V or N m) applied over [k, k+1), kind (N,) index of each trajectory's excitation in
    :data:`EXCITATION_KINDS` (None: unknown)."""

    theta: torch.Tensor
    u: torch.Tensor
    kind: torch.Tensor | None = None

    @property
    def n_traj(self) -> int:
        return self.theta.shape[0]

    def subset(self, idx: torch.Tensor | slice) -> Trajectories:
        kind = None if self.kind is None else self.kind[idx]
        return Trajectories(self.theta[idx], self.u[idx], kind)

    def of_kind(self, name: str) -> Trajectories:
        """The trajectories excited by ``name`` (one of :data:`EXCITATION_KINDS`)."""
        if self.kind is None:
            raise ValueError("these trajectories carry no excitation kinds")
        return self.subset(torch.nonzero(self.kind == EXCITATION_KINDS.index(name)).flatten())

    @staticmethod
    def cat(parts: Sequence[Trajectories]) -> Trajectories:
        """Concatenate along trajectories (all parts must have kinds, or none)."""
        kinds = [p.kind for p in parts]
        kind = None if any(k is None for k in kinds) else torch.cat(kinds)  # type: ignore[arg-type]
        return Trajectories(
            torch.cat([p.theta for p in parts]), torch.cat([p.u for p in parts]), kind
        )


class Pairs(NamedTuple):
    """One-step training pairs, each (M, n): θ(k), θ(k−1) rad, u(k), u(k−1), θ(k+1) rad."""

    theta: torch.Tensor
    theta_prev: torch.Tensor
    u: torch.Tensor
    u_prev: torch.Tensor
    theta_next: torch.Tensor


class Windows(NamedTuple):
    """H-step windows: θ(k), θ(k−1) (M, n) rad, u(k…k+H−1) (M, H, n), u(k−1) (M, n) and the
    true θ(k+1…k+H) (M, H, n) rad."""

    theta: torch.Tensor
    theta_prev: torch.Tensor
    inputs: torch.Tensor
    u_prev: torch.Tensor
    future: torch.Tensor


def _kind_rows(kinds: str | Mapping[str, float], n_traj: int) -> torch.Tensor:
    """(n_traj,) kind index per trajectory: one kind for all, or contiguous blocks in proportion
    to the shares of a mapping {kind: share} (largest remainder, so the counts sum to n_traj)."""
    if not KINDS.test(kinds):
        raise ValueError(bad("data.kinds", kinds, KINDS.allowed))
    shares = (
        {kinds: 1.0} if isinstance(kinds, str) else {str(k): float(v) for k, v in kinds.items()}
    )
    total = sum(shares.values())
    exact = {k: n_traj * v / total for k, v in shares.items()}
    counts = {k: int(math.floor(x)) for k, x in exact.items()}
    by_remainder = sorted(exact, key=lambda k: counts[k] - exact[k])
    for k in by_remainder[: n_traj - sum(counts.values())]:
        counts[k] += 1
    return torch.cat(
        [torch.full((c,), EXCITATION_KINDS.index(k), dtype=torch.int64) for k, c in counts.items()]
    )


class _Collector:
    """The batched excitation of :func:`collect_trajectories`: the plant, the drawn amplitudes
    and the pattern state of B = n_traj trajectories (every draw in the same order as one loop,
    so a seed gives the same data)."""

    def __init__(self, robot: Any, n_traj: int, seed: int, sample_time: float, substeps: int,
                 opts: ExcitationOptions):
        self.robot, self.n_traj, self.T, self.opts = robot, n_traj, float(sample_time), opts
        self.closed = opts.excitation == "feedback"
        self.fb = opts.feedback or Feedback()
        self.hold = self.fb.hold if self.closed and self.fb.hold is not None else opts.hold
        self.g = torch.Generator().manual_seed(seed)
        f64 = torch.float64
        self.n = n = robot.n_joints
        self.kind = _kind_rows(opts.kinds, n_traj)
        self.plant = Plant(robot, sample_time=sample_time, substeps=substeps, batch_size=n_traj, dtype=f64)
        lower = robot.description.lower.to(f64)
        upper = robot.description.upper.to(f64)
        self.u_max = robot.u_max.to(f64)
        vel = robot.description.velocity_limits.to(f64)
        self.vel = torch.where(torch.isfinite(vel) & (vel > 0), vel, torch.ones_like(vel))
        self.speed = self.vel if self.closed else robot.no_load_speed().to(f64)
        self.band_lo, self.band_hi = lower + opts.limit_margin, upper - opts.limit_margin
        if self.closed and self.fb.spread is not None:  # around the start posture
            home = torch.as_tensor(robot.run_defaults.get("theta0", (lower + upper) / 2), dtype=f64)
            self.region_lo = torch.maximum(self.band_lo, home - self.fb.spread)
            self.region_hi = torch.minimum(self.band_hi, home + self.fb.spread)
            theta0 = self.region_lo + (self.region_hi - self.region_lo) * self.rand(n_traj, n)
        else:
            self.region_lo, self.region_hi = self.band_lo, self.band_hi
            theta0 = opts.init_fraction * (lower + (upper - lower) * self.rand(n_traj, n))
        qd0 = opts.init_speed * self.speed * (2 * self.rand(n_traj, n) - 1)
        self.theta = self.plant.reset(theta0, qd0)
        amp_range = self.fb.amplitude if self.closed else opts.amplitude
        self.amp = self.u_max * self.log_uniform(*amp_range)
        self.amp_dither = self.u_max * self.log_uniform(*amp_range)
        self.step_size = self.amp * self.log_uniform(*opts.walk_step)
        lo, hi = opts.switch_prob
        self.p_switch = lo + (hi - lo) * self.rand(n_traj, n)
        self.walk = self.amp * (2 * self.rand(n_traj, n) - 1)
        self.sign = torch.where(self.rand(n_traj, n) < 0.5, -1.0, 1.0).to(f64)
        self.level = torch.zeros(n_traj, n, dtype=f64)
        self.left = torch.zeros(n_traj, n, dtype=torch.int64)
        self.draw(torch.ones(n_traj, n, dtype=torch.bool))
        if self.closed:
            self.ref, self.ref_speed = self.theta.clone(), torch.zeros_like(self.theta)
            self.goal, self.goal_speed = self.theta.clone(), torch.zeros_like(self.theta)
            self.dwell = torch.zeros(n_traj, n, dtype=torch.int64)
            self.omega = self.log_uniform(*self.fb.bandwidth, n_traj, 1) / self.T
            self.armature = robot.actuator.armature.to(f64)

    def rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.g, dtype=torch.float64)

    def log_uniform(self, lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo * (hi / lo) ** self.rand(*(shape or (self.n_traj, self.n)))

    def draw(self, expired: torch.Tensor) -> None:
        """New levels and holds for the expired joints; open loop, flipped when the level, held
        for the whole hold at no-load speed, would leave the band (so the guard rarely acts)."""
        hold_new = torch.randint(self.hold[0], self.hold[1] + 1, (self.n_traj, self.n), generator=self.g)
        lvl = self.amp * (2 * self.rand(self.n_traj, self.n) - 1)
        if not self.closed:
            travel = self.speed * (lvl / self.u_max) * hold_new.to(torch.float64) * self.T
            out = (self.theta + travel > self.band_hi) | (self.theta + travel < self.band_lo)
            lvl = torch.where(out, -lvl, lvl)
        self.level = torch.where(expired, lvl, self.level)
        self.left = torch.where(expired, hold_new, self.left)

    def pattern(self) -> torch.Tensor:
        """p(k) (B, n): each trajectory's kind of pattern, advanced by one sample."""
        shape = (self.n_traj, self.n)
        noise = 2 * self.rand(*shape) - 1
        step = self.step_size * torch.randn(*shape, generator=self.g, dtype=torch.float64)
        self.walk = torch.minimum(torch.maximum(self.walk + step, -self.amp), self.amp)
        self.sign = torch.where(self.rand(*shape) < self.p_switch, -self.sign, self.sign)
        candidates = (
            self.level,
            self.amp * noise,
            self.walk,
            self.amp * self.sign,
            torch.minimum(torch.maximum(self.level + self.amp_dither * noise, -self.u_max), self.u_max),
        )
        row_kind = self.kind.unsqueeze(-1).expand(*shape)
        return torch.stack(candidates, -1).gather(-1, row_kind.unsqueeze(-1)).squeeze(-1)

    def feedback_input(self, nominal: torch.Tensor, guarded: torch.Tensor) -> torch.Tensor:
        """The computed-torque PD toward the moving references plus the pattern (no pattern
        where the guard acts): references go to the goal at the goal's speed, dwell, then a new
        goal."""
        shape, T, theta = (self.n_traj, self.n), self.T, self.theta
        arrived = (self.goal - self.ref).abs() <= 1e-12
        new_goal = arrived & (self.dwell <= 0)
        self.goal = torch.where(new_goal, self.region_lo + (self.region_hi - self.region_lo) * self.rand(*shape),
                                self.goal)
        self.goal_speed = torch.where(new_goal, self.vel * self.log_uniform(*self.fb.speed), self.goal_speed)
        self.dwell = torch.where(new_goal, torch.randint(self.fb.dwell[0], self.fb.dwell[1] + 1, shape,
                                                         generator=self.g), self.dwell - arrived.long())
        move = torch.minimum(torch.maximum(self.goal - self.ref, -self.goal_speed * T), self.goal_speed * T)
        self.ref = self.ref + move
        self.ref_speed = move / T
        terms = self.robot.dynamics.terms(theta, torch.zeros_like(theta), self.robot.link_masses)
        inertia = terms.mass_matrix + torch.diag(self.armature)
        accel = self.omega * (self.omega * (self.ref - theta) + 2.0 * (self.ref_speed - self.plant.theta_dot))
        pd = (inertia @ accel.unsqueeze(-1)).squeeze(-1)
        pattern = torch.where(guarded, torch.zeros_like(nominal), nominal)
        holding = 0.0 if self.robot.actuator.gravity_compensation else terms.gravity  # the robot may compensate
        return torch.minimum(torch.maximum(holding + pd + pattern, -self.u_max), self.u_max)

    def step(self, prev: torch.Tensor) -> torch.Tensor:
        """Apply one sample's input (the guard, then the pattern or the PD); returns it."""
        self.draw(self.left <= 0)
        nominal = self.pattern()
        ahead = self.theta + self.opts.lookahead * (self.theta - prev)
        guard_hi, guard_lo = ahead > self.band_hi, ahead < self.band_lo
        guarded = guard_hi | guard_lo
        if self.closed:
            v = self.feedback_input(nominal, guarded)
        else:
            push = self.u_max * (0.5 + 0.5 * self.rand(self.n_traj, self.n))
            v = torch.where(guard_hi, -push, torch.where(guard_lo, push, nominal))
        # a guarded piecewise level is redrawn once the joint is back in the band
        self.level = torch.where(guarded, v if not self.closed else torch.zeros_like(v), self.level)
        self.left = torch.where(guarded, torch.ones_like(self.left), self.left)
        self.theta = self.plant.step(v)
        self.left = self.left - 1
        return v


def collect_trajectories(robot: Any, n_traj: int, n_steps: int, seed: int, sample_time: float, substeps: int = 10,
                         options: ExcitationOptions | None = None, link_masses: dict[int, float] | None = None,
                         mass_change_at: int = 0, **values: Any) -> Trajectories:
    """Excitation trajectories of the plant (see the module docstring), all B = n_traj simulated
    in one batch at the sample time T = ``sample_time`` s (``substeps`` RK4 steps per sample).

    Args:
        robot: the nominal :class:`nnmpc.robot.ActuatedArm`.
        n_traj, n_steps: number of trajectories and samples per trajectory (K).
        seed: RNG seed (initial states, inputs, holds).
        options: an :class:`ExcitationOptions`, or its fields as keyword ``values``.
        link_masses: {link number: kg} changes to the plant (not the nominal robot), applied
            from sample ``mass_change_at`` on (0: from the start).
    """
    opts = options if options is not None else ExcitationOptions(**values)
    raise_problems(problems(ExcitationOptions, {"excitation": opts.excitation}, "data."))
    if opts.excitation == "auto":
        opts = dataclasses.replace(opts, excitation=auto_excitation(robot))
    run = _Collector(robot, n_traj, seed, sample_time, substeps, opts)
    thetas, inputs = [run.theta], []
    prev = run.theta
    for k in range(n_steps):
        if k == mass_change_at:
            for link, mass in (link_masses or {}).items():
                run.plant.set_link_mass(link, mass)
        theta = run.theta
        inputs.append(run.step(prev))
        prev = theta
        thetas.append(run.theta)
    return Trajectories(torch.stack(thetas, 1), torch.stack(inputs, 1), run.kind)


def one_step_pairs(data: Trajectories) -> Pairs:
    """(θ(k), θ(k−1), V(k), V(k−1), θ(k+1)) for k = 1 … K−1, flattened: each (N·(K−1), n).

    Note the information limit of the paper's inputs (θ(k), Δθ(k), V_i(k)): the joint velocity at
    sample k depends on V(k−1) as well, so with those inputs every voltage switch
    V(k) ≠ V(k−1) leaves an error no fit removes (largest on the fast joints 3–4); the
    ``paper+prev_voltage`` and ``all+prev`` inputs take u(k−1) too.
    """
    th, v = data.theta, data.u
    n = th.shape[-1]
    return Pairs(
        th[:, 1:-1].reshape(-1, n),
        th[:, :-2].reshape(-1, n),
        v[:, 1:].reshape(-1, n),
        v[:, :-1].reshape(-1, n),
        th[:, 2:].reshape(-1, n),
    )


def horizon_windows(data: Trajectories, horizon: int) -> Windows:
    """Every window of ``horizon`` steps, for k = 1 … K−H (see :class:`Windows`)."""
    th, v = data.theta, data.u
    k_max = th.shape[1] - 1
    ks = range(1, k_max - horizon + 1)
    return Windows(
        torch.cat([th[:, k] for k in ks]),
        torch.cat([th[:, k - 1] for k in ks]),
        torch.cat([v[:, k : k + horizon] for k in ks]),
        torch.cat([v[:, k - 1] for k in ks]),
        torch.cat([th[:, k + 1 : k + 1 + horizon] for k in ks]),
    )


def input_scaling(
    data: Trajectories, inputs: Inputs = "paper"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-joint-net offset and scale (n, n_in): mean and std over the data of (θ, Δθ) and the
    inputs: u_i for ``paper`` inputs (and u_i(k−1), with the same statistics, for
    ``paper+prev_voltage``), every u_j for ``all`` (and u_j(k−1) for ``all+prev``)."""
    th, tp, v, _, _ = one_step_pairs(data)
    n = th.shape[-1]
    state = torch.cat([th, th - tp], -1)  # (M, 2n)
    mean_s, std_s = state.mean(0), state.std(0)
    if inputs in ALL_INPUTS:
        reps = 2 if inputs in PREV_INPUTS else 1
        offset = torch.cat([mean_s, *[v.mean(0)] * reps]).expand(n, -1)
        scale = torch.cat([std_s, *[v.std(0)] * reps]).expand(n, -1)
        return offset.clone(), scale.clamp_min(1e-6)
    n_v = 2 if inputs == "paper+prev_voltage" else 1
    offset = torch.cat([mean_s.expand(n, 2 * n), v.mean(0).unsqueeze(-1).expand(n, n_v)], -1)
    scale = torch.cat([std_s.expand(n, 2 * n), v.std(0).unsqueeze(-1).expand(n, n_v)], -1)
    return offset, scale.clamp_min(1e-6)


def split_by_kind(
    data: Trajectories, kinds: str | Mapping[str, float], n_val: int, seed: int
) -> tuple[Trajectories, Trajectories]:
    """(train, val): ``n_val`` held-out whole trajectories, drawn at random within each
    excitation kind in the proportions of ``kinds`` (so both splits have every kind)."""
    if data.kind is None:
        raise ValueError("split_by_kind needs trajectories with kinds")
    g = torch.Generator().manual_seed(seed)
    want = torch.bincount(_kind_rows(kinds, n_val), minlength=len(EXCITATION_KINDS))
    val_idx, train_idx = [], []
    for k in range(len(EXCITATION_KINDS)):
        rows = torch.nonzero(data.kind == k).flatten()
        rows = rows[torch.randperm(rows.numel(), generator=g)]
        n_k = min(int(want[k]), rows.numel())
        val_idx.append(rows[:n_k])
        train_idx.append(rows[n_k:])
    return data.subset(torch.cat(train_idx)), data.subset(torch.cat(val_idx))
