"""Offline pretraining of the joint predictor on random-excitation data (SPEC §5).

    python -m train.pretrain                      # checkpoint in the Hydra run dir
    python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt

(console script: ``nnmpc-pretrain``). Steps:

1. Data: B parallel trajectories of the nominal plant (seeded), random initial angles within
   the joint limits and random initial speeds, random piecewise-constant voltages within
   ±V_max (log-uniform amplitude per trajectory and joint, random hold times), sampled at T.
   A guard keeps the angles inside the limits: when θ_i(k) + lookahead·Δθ_i(k) leaves the band
   [lower + margin, upper − margin], joint i gets a random voltage of 0.5–1 V_max pushing it
   back (strong enough to beat gravity whatever the trajectory's amplitude); and a new level is
   flipped in sign when, held at no-load speed for its whole hold, it would leave that band, so
   the guard seldom has to act (each guard action is a voltage switch the nets cannot see
   coming, see ``one_step_pairs``).
2. Fit all weights (hidden and output layer) with Adam on the one-step squared error of the
   output target (angle or increment), plus optionally the N-step rollout error, with input
   scaling from the training data and a held-out validation split (whole trajectories).
3. Report one-step and N-step RMSE per joint (rad) on the validation trajectories (logged and
   saved as JSON), and write the checkpoint atomically (:mod:`nnmpc.predictors.checkpoint`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.io import write_json_atomic
from nnmpc.predictors.checkpoint import robot_signature, save_checkpoint
from nnmpc.predictors.joint_mlp import JointMLPPredictor, Target
from nnmpc.robot import Plant

log = logging.getLogger(__name__)


@dataclass
class Trajectories:
    """Sampled plant data: theta (N, K+1, n) rad at samples 0…K, voltage (N, K, n) V applied
    over [k, k+1)."""

    theta: torch.Tensor
    voltage: torch.Tensor

    @property
    def n_traj(self) -> int:
        return self.theta.shape[0]

    def subset(self, idx: torch.Tensor | slice) -> Trajectories:
        return Trajectories(self.theta[idx], self.voltage[idx])


def collect_trajectories(
    robot: Any,
    n_traj: int,
    n_steps: int,
    seed: int,
    sample_time: float = 0.5,
    substeps: int = 10,
    hold: tuple[int, int] = (1, 8),
    amplitude: tuple[float, float] = (0.1, 1.0),
    init_fraction: float = 0.8,
    init_speed: float = 0.3,
    limit_margin: float = 0.35,
    lookahead: float = 4.0,
    link_masses: dict[int, float] | None = None,
    mass_change_at: int = 0,
) -> Trajectories:
    """Random-excitation trajectories of the plant, all B = n_traj simulated in one batch.

    Args:
        robot: the nominal :class:`nnmpc.robot.ActuatedArm`.
        n_traj, n_steps: number of trajectories and samples per trajectory (K).
        seed: RNG seed (initial states, voltages, holds).
        hold: min and max hold time of a voltage level, in samples (per joint).
        amplitude: range of the voltage amplitude, fractions of V_max, drawn log-uniformly per
            trajectory and joint (so slow, NMPC-like motions are as common as fast ones).
        init_fraction: θ(0) uniform in init_fraction × [lower, upper].
        init_speed: θ̇(0) uniform in ±init_speed × the joint's no-load speed.
        limit_margin, lookahead: the limit guard (rad, samples), see the module docstring.
        link_masses: {link number: kg} changes to the plant (not the nominal robot), applied
            from sample ``mass_change_at`` on (0: from the start).
    """
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    n = robot.n_joints
    plant = Plant(robot, sample_time=sample_time, substeps=substeps, batch_size=n_traj, dtype=f64)
    lower = robot.description.lower.to(f64)
    upper = robot.description.upper.to(f64)
    vmax = float(robot.v_max)
    u = torch.rand(n_traj, n, generator=g, dtype=f64)
    theta0 = init_fraction * (lower + (upper - lower) * u)
    speed = robot.no_load_speed().to(f64)
    qd0 = init_speed * speed * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
    theta = plant.reset(theta0, qd0)
    lo, hi = amplitude
    amp = vmax * lo * (hi / lo) ** torch.rand(n_traj, n, generator=g, dtype=f64)
    level = amp * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
    left = torch.randint(hold[0], hold[1] + 1, (n_traj, n), generator=g)
    band_lo, band_hi = lower + limit_margin, upper - limit_margin

    def draw(theta: torch.Tensor, expired: torch.Tensor) -> None:
        """New levels and holds for the expired joints, flipped when the level, held for the
        whole hold at no-load speed, would leave the band (so the guard rarely has to act)."""
        nonlocal level, left
        hold_new = torch.randint(hold[0], hold[1] + 1, (n_traj, n), generator=g)
        lvl = amp * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
        travel = speed * (lvl / vmax) * hold_new.to(f64) * sample_time
        out = (theta + travel > band_hi) | (theta + travel < band_lo)
        lvl = torch.where(out, -lvl, lvl)
        level = torch.where(expired, lvl, level)
        left = torch.where(expired, hold_new, left)

    level = torch.zeros(n_traj, n, dtype=f64)
    left = torch.zeros(n_traj, n, dtype=torch.int64)
    draw(theta, torch.ones(n_traj, n, dtype=torch.bool))
    thetas, volts = [theta], []
    prev = theta
    for k in range(n_steps):
        if k == mass_change_at:
            for link, mass in (link_masses or {}).items():
                plant.set_link_mass(link, mass)
        draw(theta, left <= 0)
        ahead = theta + lookahead * (theta - prev)
        push = vmax * (0.5 + 0.5 * torch.rand(n_traj, n, generator=g, dtype=f64))
        guard_hi, guard_lo = ahead > band_hi, ahead < band_lo
        v = torch.where(guard_hi, -push, torch.where(guard_lo, push, level))
        # a guard voltage is held until the joint is back in the band
        level = torch.where(guard_hi | guard_lo, v, level)
        left = torch.where(guard_hi | guard_lo, torch.ones_like(left), left)
        prev = theta
        theta = plant.step(v)
        left = left - 1
        thetas.append(theta)
        volts.append(v)
    return Trajectories(torch.stack(thetas, 1), torch.stack(volts, 1))


def one_step_pairs(data: Trajectories) -> tuple[torch.Tensor, ...]:
    """(θ(k), θ(k−1), V(k), θ(k+1)) for k = 1 … K−1, flattened: each (N·(K−1), n).

    Note the information limit of the paper's inputs (θ(k), Δθ(k), V_i(k)): the joint velocity at
    sample k depends on V(k−1) as well, which the nets do not see, so every voltage switch
    V(k) ≠ V(k−1) leaves an error no fit removes (largest on the fast joints 3–4).
    """
    th = data.theta
    n = th.shape[-1]
    return (
        th[:, 1:-1].reshape(-1, n),
        th[:, :-2].reshape(-1, n),
        data.voltage[:, 1:].reshape(-1, n),
        th[:, 2:].reshape(-1, n),
    )


def horizon_windows(data: Trajectories, horizon: int) -> tuple[torch.Tensor, ...]:
    """Every window of ``horizon`` steps: θ(k), θ(k−1) (M, n), V(k…k+H−1) (M, H, n) and the
    true θ(k+1…k+H) (M, H, n), for k = 1 … K−H."""
    th, v = data.theta, data.voltage
    k_max = th.shape[1] - 1
    ks = range(1, k_max - horizon + 1)
    theta = torch.cat([th[:, k] for k in ks])
    theta_prev = torch.cat([th[:, k - 1] for k in ks])
    volts = torch.cat([v[:, k : k + horizon] for k in ks])
    future = torch.cat([th[:, k + 1 : k + 1 + horizon] for k in ks])
    return theta, theta_prev, volts, future


def input_scaling(data: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-joint-net offset and scale (n, 2n+1): mean and std of (θ, Δθ, V_i) over the data."""
    th, tp, v, _ = one_step_pairs(data)
    n = th.shape[-1]
    state = torch.cat([th, th - tp], -1)  # (M, 2n)
    mean_s, std_s = state.mean(0), state.std(0)
    offset = torch.cat([mean_s.expand(n, 2 * n), v.mean(0).unsqueeze(-1)], -1)
    scale = torch.cat([std_s.expand(n, 2 * n), v.std(0).unsqueeze(-1)], -1)
    return offset, scale.clamp_min(1e-6)


@torch.no_grad()
def evaluate(model: JointMLPPredictor, data: Trajectories, horizon: int) -> dict[str, list[float]]:
    """One-step and ``horizon``-step RMSE per joint (rad); the N-step error is that of the last
    prediction of every window (θ̂(k+H) − θ(k+H)), over all windows."""
    th, tp, v, nxt = one_step_pairs(data)
    dt = model.W1.dtype
    one = model.step(th.to(dt), tp.to(dt), v.to(dt)) - nxt.to(dt)
    theta, theta_prev, volts, future = (t.to(dt) for t in horizon_windows(data, horizon))
    roll = model.rollout(theta, theta_prev, volts)
    err = roll - future
    return {
        "one_step_rmse": one.pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse": err[:, -1].pow(2).mean(0).sqrt().tolist(),
        f"{horizon}_step_rmse_all_steps": err.pow(2).mean((0, 1)).sqrt().tolist(),
    }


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
) -> list[dict[str, float]]:
    """Fit all weights in three phases; returns the progress history.

    1. Adam on the one-step loss ½·mean Σ_i (x_i − x̂_i)², ``iterations`` steps, cosine decay
       lr → lr_final, minibatches of ``batch_size`` pairs (None: full batch);
    2. ``lbfgs_iterations`` of full-batch L-BFGS on the same loss (0: skip);
    3. ``multistep_iterations`` of Adam (lr ``multistep_lr``, cosine to 1 %) on the one-step loss
       plus ``multistep_weight`` × ½·mean squared ``multistep_horizon``-step rollout error.
    """
    g = torch.Generator().manual_seed(seed)
    dt = model.W1.dtype
    th, tp, v, nxt = (t.to(dt) for t in one_step_pairs(train))
    x = model.target_of(nxt, th)
    val_th, val_tp, val_v, val_nxt = (t.to(dt) for t in one_step_pairs(val))
    m = th.shape[0]
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()

    def batch(size: int | None, total: int) -> torch.Tensor | slice:
        if size is None or size >= total:
            return slice(None)
        return torch.randint(0, total, (size,), generator=g)

    def one_step_loss(idx: torch.Tensor | slice) -> torch.Tensor:
        return 0.5 * (x[idx] - model.output(th[idx], tp[idx], v[idx])).pow(2).sum(-1).mean()

    def record(phase: str, it: int, total: int, loss: torch.Tensor, lr_now: float) -> None:
        with torch.no_grad():
            val_rmse = (model.step(val_th, val_tp, val_v) - val_nxt).pow(2).mean().sqrt()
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
        lbfgs = torch.optim.LBFGS(
            model.parameters(),
            lr=1.0,
            max_iter=lbfgs_iterations,
            history_size=50,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-12,
            tolerance_change=1e-15,
        )

        def closure() -> torch.Tensor:
            lbfgs.zero_grad(set_to_none=True)
            loss = one_step_loss(slice(None))
            loss.backward()
            return loss

        lbfgs.step(closure)
        with torch.no_grad():
            loss = one_step_loss(slice(None))
        record("lbfgs", lbfgs_iterations, lbfgs_iterations, loss, 1.0)

    if multistep_iterations > 0 and multistep_weight > 0:
        win = [t.to(dt) for t in horizon_windows(train, multistep_horizon)]
        mw = win[0].shape[0]
        opt = torch.optim.Adam(model.parameters(), lr=multistep_lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=multistep_iterations, eta_min=multistep_lr / 100
        )
        for it in range(1, multistep_iterations + 1):
            widx = batch(batch_size, mw)
            roll = model.rollout(win[0][widx], win[1][widx], win[2][widx])
            loss = (
                one_step_loss(batch(batch_size, m))
                + multistep_weight * 0.5 * (roll - win[3][widx]).pow(2).sum(-1).mean()
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if it % log_every == 0 or it == multistep_iterations:
                record("multistep", it, multistep_iterations, loss, float(sched.get_last_lr()[0]))
    return history


def format_table(metrics: dict[str, list[float]], horizon: int) -> str:
    """The per-joint RMSE table (rad)."""
    n = len(metrics["one_step_rmse"])
    head = "joint       " + "".join(f"{i + 1:>11d}" for i in range(n))
    rows = [head]
    for key, label in (("one_step_rmse", "1-step"), (f"{horizon}_step_rmse", f"{horizon}-step")):
        rows.append(f"{label + ' RMSE':<12}" + "".join(f"{v:11.2e}" for v in metrics[key]))
    return "\n".join(rows)


def pretrain(cfg: DictConfig, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Collect data, fit, evaluate, write checkpoint and metrics. Returns a summary dict with
    ``model``, ``metrics``, ``history``, ``checkpoint`` and ``metrics_path``."""
    torch.set_num_threads(int(cfg.torch_threads))
    torch.manual_seed(int(cfg.seed))
    out = Path(out_dir) if out_dir is not None else Path.cwd()
    robot = instantiate(cfg.robot)
    dc = cfg.data
    common: dict[str, Any] = {
        "sample_time": float(cfg.sample_time),
        "substeps": int(cfg.plant.substeps),
        "hold": (int(dc.hold[0]), int(dc.hold[1])),
        "amplitude": (float(dc.amplitude[0]), float(dc.amplitude[1])),
        "init_fraction": float(dc.init_fraction),
        "init_speed": float(dc.init_speed),
        "limit_margin": float(dc.limit_margin),
        "lookahead": float(dc.lookahead),
    }
    t0 = time.perf_counter()
    n_total = int(dc.n_train) + int(dc.n_val)
    data = collect_trajectories(robot, n_total, int(dc.steps), int(cfg.seed), **common)
    log.info(
        "collected %d trajectories x %d samples in %.1f s (|theta| max %.2f rad)",
        n_total,
        int(dc.steps),
        time.perf_counter() - t0,
        float(data.theta.abs().max()),
    )
    perm = torch.randperm(n_total, generator=torch.Generator().manual_seed(int(cfg.seed) + 1))
    train = data.subset(perm[: int(dc.n_train)])
    val = data.subset(perm[int(dc.n_train) :])
    dtype = getattr(torch, str(cfg.model.dtype))
    offset, scale = input_scaling(train)
    model = JointMLPPredictor(
        n_joints=robot.n_joints,
        hidden=int(cfg.model.hidden),
        target=cast(Target, str(cfg.model.target)),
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
    )
    horizon = int(cfg.eval.horizon)
    metrics = evaluate(model, val, horizon)
    metrics_train = evaluate(model, train, horizon)
    log.info("validation RMSE per joint (rad):\n%s", format_table(metrics, horizon))
    sig = robot_signature(robot, float(cfg.sample_time))
    ckpt_path = Path(cfg.output.checkpoint) if cfg.output.checkpoint else out / "joint_mlp.pt"
    all_metrics = {"validation": metrics, "train": metrics_train, "history": history}
    save_checkpoint(
        ckpt_path,
        model,
        sig,
        config=OmegaConf.to_container(cfg, resolve=True),  # type: ignore[arg-type]
        metrics=all_metrics,
    )
    metrics_path = out / "pretrain_metrics.json"
    write_json_atomic(metrics_path, {"checkpoint": str(ckpt_path), **all_metrics})
    log.info("checkpoint written to %s; metrics to %s", ckpt_path, metrics_path)
    worst = max(metrics[f"{horizon}_step_rmse"])
    if not math.isfinite(worst):
        raise RuntimeError("pretraining diverged: non-finite validation error")
    return {
        "model": model,
        "metrics": metrics,
        "history": history,
        "checkpoint": ckpt_path,
        "metrics_path": metrics_path,
    }


@hydra.main(version_base="1.3", config_path="../conf", config_name="pretrain")
def main(cfg: DictConfig) -> None:
    """Console entry point ``nnmpc-pretrain``."""
    pretrain(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
