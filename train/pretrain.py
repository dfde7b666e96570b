"""Offline pretraining of the joint predictor on excitation data of the nominal plant (docs/model.md#pretraining).

    python -m train.pretrain                      # checkpoint in the Hydra run dir
    python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt
    python -m train.pretrain model.inputs=paper \
        output.checkpoint=nnmpc/predictors/checkpoints/paper4dof_paper_inputs.pt

(console script: ``nnmpc-pretrain``; the two commands above regenerate the packaged
checkpoints, about 2–3 min each on one thread). Steps:

1. Data: B parallel trajectories of the nominal plant (seeded), random initial angles within
   the joint limits and random initial speeds, sampled at T (the robot's ``sample_time``), under a
   mix of input patterns (``data.kinds``, see :func:`collect_trajectories`): docs/model.md#pretraining's random
   piecewise-constant inputs, and patterns that change every sample as the NMPC's plans do
   (per-sample random inputs, random walks, bang-bang, dithered levels), all within ±u_max per
   joint. ``data.excitation``: ``open_loop`` (the DC-motor arm: the patterns are the voltages, a
   guard keeps the angles inside the limits) or ``feedback`` (torque-driven arms, which fall under
   gravity and speed up without bound under open-loop torques: a data-collection PD with gravity
   feed-forward tracks random joint references, the patterns are added to its torque);
   ``auto`` picks by the actuator.
2. Fit all weights (hidden and output layer) with Adam and L-BFGS on the one-step squared error
   of the output target (angle or increment), then with Adam on the one-step plus the N-step
   rollout error (the NMPC uses 5-step rollouts), with input scaling from the training data and
   a held-out validation split (whole trajectories, every kind).
3. Report one-step and N-step RMSE per joint (rad) on the validation trajectories, overall and
   per excitation kind (logged and saved as JSON), and write the checkpoint atomically
   (:mod:`nnmpc.predictors.checkpoint`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, cast

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.cli import conf_dir, exit_user_error, precheck, without_hydra
from nnmpc.errors import ConfigError, UserError, debug_requested, describe, find_user_error
from nnmpc.io import write_json_atomic
from nnmpc.predictors.checkpoint import robot_signature, save_checkpoint
from nnmpc.predictors.joint_mlp import ALL_INPUTS, PREV_INPUTS, Inputs, JointMLPPredictor, Target
from nnmpc.robot import Plant
from nnmpc.rundir import register_resolvers
from nnmpc.validation import validate_pretrain_config

log = logging.getLogger(__name__)


EXCITATION_KINDS = ("piecewise", "per_sample", "random_walk", "bang_bang", "dither")
"""Input patterns of :func:`collect_trajectories`, per trajectory (see its docstring)."""

EXCITATIONS = ("auto", "open_loop", "feedback")
"""How the patterns drive the plant (``data.excitation``, see :func:`collect_trajectories`)."""

MODEL_INPUTS = ("auto", "paper", "paper+prev_voltage", "all", "all+prev")
"""``model.inputs`` of the pretraining config: a :data:`~nnmpc.predictors.joint_mlp.INPUTS` option, or
``auto`` (:func:`auto_inputs`)."""


def auto_excitation(robot: Any) -> str:
    """``open_loop`` for DC-motor arms (their back-EMF damping bounds the speed, docs/model.md#plant), ``feedback``
    for every other actuator (a torque source: no such damping, and gravity to hold)."""
    return "open_loop" if robot.actuator.constants().get("type") == "dc_motor" else "feedback"


def auto_inputs(robot: Any) -> str:
    """``paper+prev_voltage`` for DC-motor arms (behind the gears the joints are nearly decoupled),
    ``all+prev`` for every other actuator (joints coupled through M⁻¹). Chosen by measurement:
    ``benchmarks/predictors.py --robots panda ur5`` compares the options on held-out data."""
    return "paper+prev_voltage" if robot.actuator.constants().get("type") == "dc_motor" else "all+prev"


@dataclass(frozen=True)
class Feedback:
    """The data-collection controller of ``excitation="feedback"`` (ranges drawn per trajectory,
    log-uniformly unless said otherwise).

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

    amplitude: tuple[float, float] = (0.002, 0.05)
    speed: tuple[float, float] = (0.02, 0.5)
    bandwidth: tuple[float, float] = (0.1, 0.5)
    dwell: tuple[int, int] = (0, 20)
    spread: float | None = None
    hold: tuple[int, int] | None = None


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
    shares = (
        {kinds: 1.0} if isinstance(kinds, str) else {str(k): float(v) for k, v in kinds.items()}
    )
    unknown = sorted(set(shares) - set(EXCITATION_KINDS))
    if unknown:
        raise ValueError(f"unknown excitation kinds {unknown}; known: {EXCITATION_KINDS}")
    if any(v < 0 for v in shares.values()) or sum(shares.values()) <= 0:
        raise ValueError(f"excitation shares must be >= 0 with a positive sum, got {shares}")
    total = sum(shares.values())
    exact = {k: n_traj * v / total for k, v in shares.items()}
    counts = {k: int(math.floor(x)) for k, x in exact.items()}
    by_remainder = sorted(exact, key=lambda k: counts[k] - exact[k])
    for k in by_remainder[: n_traj - sum(counts.values())]:
        counts[k] += 1
    return torch.cat(
        [torch.full((c,), EXCITATION_KINDS.index(k), dtype=torch.int64) for k, c in counts.items()]
    )


def collect_trajectories(
    robot: Any,
    n_traj: int,
    n_steps: int,
    seed: int,
    sample_time: float = 0.5,
    substeps: int = 10,
    kinds: str | Mapping[str, float] = "piecewise",
    hold: tuple[int, int] = (1, 8),
    amplitude: tuple[float, float] = (0.1, 1.0),
    walk_step: tuple[float, float] = (0.05, 0.5),
    switch_prob: tuple[float, float] = (0.2, 1.0),
    init_fraction: float = 0.8,
    init_speed: float = 0.3,
    limit_margin: float = 0.35,
    lookahead: float = 4.0,
    link_masses: dict[int, float] | None = None,
    mass_change_at: int = 0,
    excitation: str = "open_loop",
    feedback: Feedback | None = None,
) -> Trajectories:
    """Excitation trajectories of the plant, all B = n_traj simulated in one batch.

    Each trajectory and joint has an amplitude a drawn log-uniformly in ``amplitude`` × u_max
    (``feedback.amplitude`` × u_max with ``excitation="feedback"``; so slow, NMPC-like motions are as
    common as fast ones) and one excitation kind, the pattern p(k):

    - ``piecewise``: random levels in ±a held for ``hold`` samples (the random excitation of docs/model.md#pretraining);
      open loop, a new level is flipped in sign when, held at no-load speed for its whole hold,
      it would leave the guard band;
    - ``per_sample``: a new uniform random input in ±a every sample (the NMPC re-plans every
      sample);
    - ``random_walk``: p(k+1) = clip(p(k) + a·s·N(0, 1), ±a), s log-uniform in ``walk_step``
      (smooth random input sequences);
    - ``bang_bang``: ±a, the sign flipping with probability p per sample, p uniform in
      ``switch_prob`` (saturated, chattering plans);
    - ``dither``: a piecewise level plus a uniform per-sample dither of a second amplitude (held
      postures with re-planning on top), clipped to ±u_max.

    ``excitation="open_loop"`` (the DC-motor arm, docs/model.md#pretraining): u(k) = p(k). A guard keeps the angles
    inside the limits: when θ_i(k) + lookahead·Δθ_i(k) leaves the band [lower + margin,
    upper − margin], joint i gets a random input of 0.5–1 u_max pushing it back (strong enough
    to beat gravity whatever the amplitude).

    ``excitation="feedback"`` (torque-driven arms): u(k) = clip(G(θ) + (M(θ) + diag(J))
    (ω² (r − θ) + 2ω (ṙ − θ̇)) + p(k), ±u_max) (without G(θ) for an actuator that compensates
    gravity itself), a computed-torque PD (critically damped at ω,
    decoupled through the nominal robot's M, G and armature J, see :class:`Feedback`) tracking
    per-joint references r(k) that move at random speeds to random goals inside the band and
    dwell there; a joint whose θ + lookahead·Δθ leaves the band gets no pattern that sample.
    This is only how the data are collected (a lab's data-collection controller); the learned
    model sees u and θ only.

    Args:
        robot: the nominal :class:`nnmpc.robot.ActuatedArm`.
        n_traj, n_steps: number of trajectories and samples per trajectory (K).
        seed: RNG seed (initial states, inputs, holds).
        kinds: one kind for every trajectory, or {kind: share} (contiguous blocks of rows).
        hold: min and max hold time of an input level, in samples (per joint).
        amplitude: range of the open-loop input amplitude, fractions of u_max.
        walk_step, switch_prob: the random-walk step and bang-bang switch probability ranges.
        init_fraction: θ(0) uniform in init_fraction × [lower, upper].
        init_speed: θ̇(0) uniform in ± this fraction of the joint's no-load speed (open loop) or
            of its velocity limit (feedback).
        limit_margin, lookahead: the limit guard (rad, samples).
        link_masses: {link number: kg} changes to the plant (not the nominal robot), applied
            from sample ``mass_change_at`` on (0: from the start).
        excitation: ``open_loop`` or ``feedback`` (``auto``: :func:`auto_excitation`).
        feedback: the feedback controller's ranges (default :class:`Feedback`).
    """
    if excitation == "auto":
        excitation = auto_excitation(robot)
    if excitation not in ("open_loop", "feedback"):
        raise ValueError(f"data.excitation={excitation!r} is invalid: allowed one of {list(EXCITATIONS)}")
    closed = excitation == "feedback"
    fb = feedback or Feedback()
    if closed and fb.hold is not None:
        hold = fb.hold
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    n = robot.n_joints
    kind = _kind_rows(kinds, n_traj)
    plant = Plant(robot, sample_time=sample_time, substeps=substeps, batch_size=n_traj, dtype=f64)
    lower = robot.description.lower.to(f64)
    upper = robot.description.upper.to(f64)
    u_max = robot.u_max.to(f64)
    vel = robot.description.velocity_limits.to(f64)
    vel = torch.where(torch.isfinite(vel) & (vel > 0), vel, torch.ones_like(vel))
    speed = vel if closed else robot.no_load_speed().to(f64)

    def rand(*shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=g, dtype=f64)

    def log_uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo * (hi / lo) ** rand(*(shape or (n_traj, n)))

    band_lo, band_hi = lower + limit_margin, upper - limit_margin
    if closed and fb.spread is not None:  # around the start posture
        home = torch.as_tensor(robot.run_defaults.get("theta0", (lower + upper) / 2), dtype=f64)
        region_lo = torch.maximum(band_lo, home - fb.spread)
        region_hi = torch.minimum(band_hi, home + fb.spread)
        theta0 = region_lo + (region_hi - region_lo) * rand(n_traj, n)
    else:
        region_lo, region_hi = band_lo, band_hi
        theta0 = init_fraction * (lower + (upper - lower) * rand(n_traj, n))
    qd0 = init_speed * speed * (2 * rand(n_traj, n) - 1)
    theta = plant.reset(theta0, qd0)
    amp_range = fb.amplitude if closed else amplitude
    amp = u_max * log_uniform(*amp_range)
    amp_dither = u_max * log_uniform(*amp_range)
    step_size = amp * log_uniform(*walk_step)
    p_switch = switch_prob[0] + (switch_prob[1] - switch_prob[0]) * rand(n_traj, n)
    walk = amp * (2 * rand(n_traj, n) - 1)
    sign = torch.where(rand(n_traj, n) < 0.5, -1.0, 1.0).to(f64)
    level = torch.zeros(n_traj, n, dtype=f64)
    left = torch.zeros(n_traj, n, dtype=torch.int64)

    def draw(theta: torch.Tensor, expired: torch.Tensor) -> None:
        """New levels and holds for the expired joints; open loop, flipped when the level, held
        for the whole hold at no-load speed, would leave the band (so the guard rarely acts)."""
        nonlocal level, left
        hold_new = torch.randint(hold[0], hold[1] + 1, (n_traj, n), generator=g)
        lvl = amp * (2 * rand(n_traj, n) - 1)
        if not closed:
            travel = speed * (lvl / u_max) * hold_new.to(f64) * sample_time
            out = (theta + travel > band_hi) | (theta + travel < band_lo)
            lvl = torch.where(out, -lvl, lvl)
        level = torch.where(expired, lvl, level)
        left = torch.where(expired, hold_new, left)

    draw(theta, torch.ones(n_traj, n, dtype=torch.bool))
    if closed:
        ref, ref_speed = theta.clone(), torch.zeros_like(theta)
        goal, goal_speed = theta.clone(), torch.zeros_like(theta)
        dwell = torch.zeros(n_traj, n, dtype=torch.int64)
        omega = log_uniform(*fb.bandwidth, n_traj, 1) / sample_time
        armature = robot.actuator.armature.to(f64)
    row_kind = kind.unsqueeze(-1).expand(n_traj, n)
    thetas, inputs = [theta], []
    prev = theta
    for k in range(n_steps):
        if k == mass_change_at:
            for link, mass in (link_masses or {}).items():
                plant.set_link_mass(link, mass)
        draw(theta, left <= 0)
        noise = 2 * rand(n_traj, n) - 1
        walk = torch.minimum(
            torch.maximum(walk + step_size * torch.randn(n_traj, n, generator=g, dtype=f64), -amp),
            amp,
        )
        sign = torch.where(rand(n_traj, n) < p_switch, -sign, sign)
        candidates = (
            level,
            amp * noise,
            walk,
            amp * sign,
            torch.minimum(torch.maximum(level + amp_dither * noise, -u_max), u_max),
        )
        nominal = torch.stack(candidates, -1).gather(-1, row_kind.unsqueeze(-1)).squeeze(-1)
        ahead = theta + lookahead * (theta - prev)
        guard_hi, guard_lo = ahead > band_hi, ahead < band_lo
        guarded = guard_hi | guard_lo
        if closed:
            # references: to the goal at the goal's speed, then dwell, then a new goal
            arrived = (goal - ref).abs() <= 1e-12
            new_goal = arrived & (dwell <= 0)
            goal = torch.where(new_goal, region_lo + (region_hi - region_lo) * rand(n_traj, n), goal)
            goal_speed = torch.where(new_goal, vel * log_uniform(*fb.speed), goal_speed)
            dwell = torch.where(new_goal, torch.randint(fb.dwell[0], fb.dwell[1] + 1, (n_traj, n), generator=g),
                                dwell - arrived.long())
            move = torch.minimum(torch.maximum(goal - ref, -goal_speed * sample_time), goal_speed * sample_time)
            ref = ref + move
            ref_speed = move / sample_time
            terms = robot.dynamics.terms(theta, torch.zeros_like(theta), robot.link_masses)
            inertia = terms.mass_matrix + torch.diag(armature)
            accel = omega * (omega * (ref - theta) + 2.0 * (ref_speed - plant.theta_dot))
            pd = (inertia @ accel.unsqueeze(-1)).squeeze(-1)
            pattern = torch.where(guarded, torch.zeros_like(nominal), nominal)
            holding = 0.0 if robot.actuator.gravity_compensation else terms.gravity  # the robot may compensate itself
            v = torch.minimum(torch.maximum(holding + pd + pattern, -u_max), u_max)
        else:
            push = u_max * (0.5 + 0.5 * rand(n_traj, n))
            v = torch.where(guard_hi, -push, torch.where(guard_lo, push, nominal))
        # a guarded piecewise level is redrawn once the joint is back in the band
        level = torch.where(guarded, v if not closed else torch.zeros_like(v), level)
        left = torch.where(guarded, torch.ones_like(left), left)
        prev = theta
        theta = plant.step(v)
        left = left - 1
        thetas.append(theta)
        inputs.append(v)
    return Trajectories(torch.stack(thetas, 1), torch.stack(inputs, 1), kind)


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


@torch.no_grad()
def evaluate(model: JointMLPPredictor, data: Trajectories, horizon: int) -> dict[str, list[float]]:
    """One-step and ``horizon``-step RMSE per joint (rad); the N-step error is that of the last
    prediction of every window (θ̂(k+H) − θ(k+H)), over all windows. u(k−1) is passed to every
    model (one without it ignores it)."""
    dt = model.W1.dtype
    th, tp, v, vp, nxt = (t.to(dt) for t in one_step_pairs(data))
    one = model.step(th, tp, v, vp) - nxt
    theta, theta_prev, inputs, u_prev, future = (t.to(dt) for t in horizon_windows(data, horizon))
    err = model.rollout(theta, theta_prev, inputs, u_prev) - future
    return {
        "one_step_rmse": one.pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse": err[:, -1].pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse_all_steps": err.pow(2).mean((0, 1)).sqrt().tolist(),
    }


def evaluate_by_kind(
    model: JointMLPPredictor, data: Trajectories, horizon: int
) -> dict[str, dict[str, list[float]]]:
    """:func:`evaluate` on all of ``data`` (key ``"all"``) and on each excitation kind in it."""
    out = {"all": evaluate(model, data, horizon)}
    if data.kind is not None:
        for name in EXCITATION_KINDS:
            part = data.of_kind(name)
            if part.n_traj:
                out[name] = evaluate(model, part, horizon)
    return out


def fit(
    model: JointMLPPredictor,
    train: Trajectories,
    val: Trajectories,
    iterations: int,
    lr: float,
    lr_final: float,
    batch_size: int | None,
    lbfgs_iterations: int,
    multistep_iterations: int,
    multistep_lr: float,
    multistep_horizon: int,
    multistep_weight: float,
    seed: int,
    log_every: int = 200,
    multistep_lbfgs_iterations: int = 0,
) -> list[dict[str, float]]:
    """Fit all weights in phases; returns the progress history.

    1. Adam on the one-step loss ½·mean Σ_i (x_i − x̂_i)², ``iterations`` steps, cosine decay
       lr → lr_final, minibatches of ``batch_size`` pairs (None: full batch);
    2. ``lbfgs_iterations`` of full-batch L-BFGS on the same loss (0: skip);
    3. ``multistep_iterations`` of Adam (lr ``multistep_lr``, cosine to 1 %) on the one-step loss
       plus ``multistep_weight`` × ½·mean over windows and steps of the squared
       ``multistep_horizon``-step rollout error (Σ over joints);
    4. ``multistep_lbfgs_iterations`` of full-batch L-BFGS on that combined loss (0: skip).
    """
    g = torch.Generator().manual_seed(seed)
    dt = model.W1.dtype
    th, tp, v, vp, nxt = (t.to(dt) for t in one_step_pairs(train))
    x = model.target_of(nxt, th)
    val_th, val_tp, val_v, val_vp, val_nxt = (t.to(dt) for t in one_step_pairs(val))
    m = th.shape[0]
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()

    def batch(size: int | None, total: int) -> torch.Tensor | slice:
        if size is None or size >= total:
            return slice(None)
        return torch.randint(0, total, (size,), generator=g)

    def one_step_loss(idx: torch.Tensor | slice) -> torch.Tensor:
        x_hat = model.output(th[idx], tp[idx], v[idx], vp[idx])
        return 0.5 * (x[idx] - x_hat).pow(2).sum(-1).mean()

    def record(phase: str, it: int, total: int, loss: torch.Tensor, lr_now: float) -> None:
        with torch.no_grad():
            val_pred = model.step(val_th, val_tp, val_v, val_vp)
            val_rmse = (val_pred - val_nxt).pow(2).mean().sqrt()
        rec = {
            "phase": phase,
            "iteration": it,
            "loss": float(loss.detach()),
            "val_one_step_rmse": float(val_rmse),
            "lr": lr_now,
            "seconds": time.perf_counter() - t0,
        }
        history.append(rec)  # type: ignore[arg-type]
        log.info(
            "%-9s %5d/%d  loss %.3e  val one-step RMSE %.3e rad  lr %.1e  %.0f s",
            phase,
            it,
            total,
            rec["loss"],
            rec["val_one_step_rmse"],
            lr_now,
            rec["seconds"],
        )

    def lbfgs_phase(phase: str, n_iter: int, loss_fn: Any) -> None:
        lbfgs = torch.optim.LBFGS(
            [p for p in model.parameters() if p.requires_grad],
            lr=1.0,
            max_iter=n_iter,
            history_size=50,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-12,
            tolerance_change=1e-15,
        )

        def closure() -> torch.Tensor:
            lbfgs.zero_grad(set_to_none=True)
            loss = loss_fn()
            loss.backward()
            return loss

        lbfgs.step(closure)
        with torch.no_grad():
            loss = loss_fn()
        record(phase, n_iter, n_iter, loss, 1.0)

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=max(iterations, 1), eta_min=lr_final
    )
    for it in range(1, iterations + 1):
        loss = one_step_loss(batch(batch_size, m))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if it % log_every == 0 or it == iterations:
            record("adam", it, iterations, loss, float(sched.get_last_lr()[0]))

    if lbfgs_iterations > 0:
        lbfgs_phase("lbfgs", lbfgs_iterations, lambda: one_step_loss(slice(None)))

    if multistep_weight <= 0 or (multistep_iterations <= 0 and multistep_lbfgs_iterations <= 0):
        return history
    win = Windows(*(t.to(dt) for t in horizon_windows(train, multistep_horizon)))
    mw = win.theta.shape[0]

    def multistep_loss(widx: torch.Tensor | slice, idx: torch.Tensor | slice) -> torch.Tensor:
        roll = model.rollout(
            win.theta[widx], win.theta_prev[widx], win.inputs[widx], win.u_prev[widx]
        )
        rollout_term = 0.5 * (roll - win.future[widx]).pow(2).sum(-1).mean()
        return one_step_loss(idx) + multistep_weight * rollout_term

    if multistep_iterations > 0:
        opt = torch.optim.Adam(model.parameters(), lr=multistep_lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=multistep_iterations, eta_min=multistep_lr / 100
        )
        for it in range(1, multistep_iterations + 1):
            loss = multistep_loss(batch(batch_size, mw), batch(batch_size, m))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if it % log_every == 0 or it == multistep_iterations:
                record("multistep", it, multistep_iterations, loss, float(sched.get_last_lr()[0]))
    if multistep_lbfgs_iterations > 0:
        lbfgs_phase(
            "ms-lbfgs",
            multistep_lbfgs_iterations,
            lambda: multistep_loss(slice(None), slice(None)),
        )
    return history


def format_table(metrics: dict[str, list[float]], horizon: int) -> str:
    """The per-joint RMSE table (rad)."""
    n = len(metrics["one_step_rmse"])
    head = "joint       " + "".join(f"{i + 1:>11d}" for i in range(n))
    rows = [head]
    for key, label in (("one_step_rmse", "1-step"), (f"{horizon}_step_rmse", f"{horizon}-step")):
        rows.append(f"{label + ' RMSE':<12}" + "".join(f"{v:11.2e}" for v in metrics[key]))
    return "\n".join(rows)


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


def data_kwargs(dc: Any, sample_time: float, substeps: int) -> dict[str, Any]:
    """Keyword arguments of :func:`collect_trajectories` from the ``data`` config group."""
    kinds = dc.get("kinds", "piecewise")
    if not isinstance(kinds, str):
        kinds = {str(k): float(v) for k, v in dict(kinds).items()}
    return {
        "sample_time": float(sample_time),
        "substeps": int(substeps),
        "kinds": kinds,
        "hold": (int(dc.hold[0]), int(dc.hold[1])),
        "amplitude": (float(dc.amplitude[0]), float(dc.amplitude[1])),
        "walk_step": (float(dc.walk_step[0]), float(dc.walk_step[1])),
        "switch_prob": (float(dc.switch_prob[0]), float(dc.switch_prob[1])),
        "init_fraction": float(dc.init_fraction),
        "init_speed": float(dc.init_speed),
        "limit_margin": float(dc.limit_margin),
        "lookahead": float(dc.lookahead),
        "excitation": str(dc.get("excitation", "open_loop")),
        "feedback": feedback_settings(dc.get("feedback")),
    }


def feedback_settings(fc: Any) -> Feedback:
    """:class:`Feedback` from the ``data.feedback`` config block (None or missing keys: defaults)."""
    if fc is None:
        return Feedback()
    base = Feedback()

    def pair(key: str, cast: Any) -> Any:
        v = fc.get(key)
        return getattr(base, key) if v is None else (cast(v[0]), cast(v[1]))

    spread = fc.get("spread")
    return Feedback(amplitude=pair("amplitude", float), speed=pair("speed", float),
                    bandwidth=pair("bandwidth", float), dwell=pair("dwell", int),
                    spread=None if spread is None else float(spread), hold=pair("hold", int))


def pretrain(cfg: DictConfig, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Collect data, fit, evaluate, write checkpoint and metrics. Returns a summary dict with
    ``model``, ``metrics`` (validation, all kinds), ``metrics_by_kind``, ``history``,
    ``checkpoint`` and ``metrics_path``."""
    validate_pretrain_config(cfg)
    robot = _build_robot(cfg)
    torch.set_num_threads(int(cfg.torch_threads))
    torch.manual_seed(int(cfg.seed))
    out = Path(out_dir) if out_dir is not None else Path.cwd()
    dc = cfg.data
    kwargs = data_kwargs(dc, float(cfg.sample_time), int(cfg.plant.substeps))
    if kwargs["excitation"] == "auto":
        kwargs["excitation"] = auto_excitation(robot)
    t0 = time.perf_counter()
    n_total = int(dc.n_train) + int(dc.n_val)
    data = collect_trajectories(robot, n_total, int(dc.steps), int(cfg.seed), **kwargs)
    log.info(
        "collected %d trajectories x %d samples (%s) in %.1f s (|theta| max %.2f rad)",
        n_total,
        int(dc.steps),
        kwargs["kinds"],
        time.perf_counter() - t0,
        float(data.theta.abs().max()),
    )
    train, val = split_by_kind(data, kwargs["kinds"], int(dc.n_val), int(cfg.seed) + 1)
    dtype = getattr(torch, str(cfg.model.dtype))
    inputs_choice = str(cfg.model.get("inputs", "paper"))
    inputs = cast(Inputs, auto_inputs(robot) if inputs_choice == "auto" else inputs_choice)
    log.info("robot %s (%d joints, %s input): excitation %s, model inputs %s, T = %g s", robot.description.name,
             robot.n_joints, robot.input_name, kwargs["excitation"], inputs, float(cfg.sample_time))
    offset, scale = input_scaling(train, inputs)
    model = JointMLPPredictor(
        n_joints=robot.n_joints,
        hidden=int(cfg.model.hidden),
        target=cast(Target, str(cfg.model.target)),
        inputs=inputs,
        in_offset=offset,
        in_scale=scale,
        generator=torch.Generator().manual_seed(int(cfg.seed) + 2),
        dtype=dtype,
    )
    tc = cfg.train
    history = fit(
        model,
        train,
        val,
        iterations=int(tc.iterations),
        lr=float(tc.lr),
        lr_final=float(tc.lr_final),
        batch_size=None if tc.batch_size is None else int(tc.batch_size),
        lbfgs_iterations=int(tc.lbfgs_iterations),
        multistep_iterations=int(tc.multistep_iterations),
        multistep_lr=float(tc.multistep_lr),
        multistep_horizon=int(tc.multistep_horizon),
        multistep_weight=float(tc.multistep_weight),
        seed=int(cfg.seed) + 3,
        log_every=int(tc.log_every),
        multistep_lbfgs_iterations=int(tc.get("multistep_lbfgs_iterations", 0)),
    )
    horizon = int(cfg.eval.horizon)
    by_kind = evaluate_by_kind(model, val, horizon)
    metrics = by_kind["all"]
    metrics_train = evaluate(model, train, horizon)
    for name, met in by_kind.items():
        log.info("validation RMSE per joint (rad), %s:\n%s", name, format_table(met, horizon))
    sig = robot_signature(robot, float(cfg.sample_time))
    ckpt_path = Path(cfg.output.checkpoint) if cfg.output.checkpoint else out / "joint_mlp.pt"
    all_metrics = {
        "validation": metrics,
        "validation_by_kind": by_kind,
        "train": metrics_train,
        "history": history,
        "seconds": time.perf_counter() - t0,
    }
    save_checkpoint(
        ckpt_path,
        model,
        sig,
        config=OmegaConf.to_container(cfg, resolve=True),  # type: ignore[arg-type]
        metrics=all_metrics,
    )
    metrics_path = out / "pretrain_metrics.json"
    write_json_atomic(metrics_path, {"checkpoint": str(ckpt_path), **all_metrics})
    log.info(
        "checkpoint written to %s; metrics to %s (%.0f s)",
        ckpt_path,
        metrics_path,
        all_metrics["seconds"],
    )
    worst = max(metrics[f"{horizon}_step_rmse"])
    if not math.isfinite(worst):
        raise RuntimeError("pretraining diverged: non-finite validation error")
    return {
        "model": model,
        "metrics": metrics,
        "metrics_by_kind": by_kind,
        "history": history,
        "checkpoint": ckpt_path,
        "metrics_path": metrics_path,
    }


PROG = "nnmpc-pretrain"


def _precheck(cfg: DictConfig) -> None:
    """Before Hydra creates the run directory: the config's values and the robot."""
    task_cfg = without_hydra(cfg)
    validate_pretrain_config(task_cfg)
    _build_robot(task_cfg)


def _build_robot(cfg: DictConfig) -> Any:
    try:
        return instantiate(cfg.robot)
    except Exception as exc:
        user = find_user_error(exc)
        if user is None:
            raise
        raise (user if isinstance(user, UserError) else ConfigError(describe(user))) from exc


def _task(cfg: DictConfig) -> None:
    try:
        pretrain(cfg, HydraConfig.get().runtime.output_dir)
    except Exception as exc:
        user = find_user_error(exc)
        if user is None or debug_requested(cfg.get("debug", False)):
            raise
        exit_user_error(user, PROG)


def main() -> None:
    """Console entry point ``nnmpc-pretrain`` (also ``python -m train.pretrain``)."""
    register_resolvers()
    precheck(PROG, "pretrain", _precheck)
    hydra.main(version_base="1.3", config_path=str(conf_dir()), config_name="pretrain")(_task)()


if __name__ == "__main__":
    main()
