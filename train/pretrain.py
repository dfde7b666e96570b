"""Offline pretraining of the joint predictor on random-excitation data (SPEC §5).

    python -m train.pretrain                      # checkpoint in the Hydra run dir
    python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt

(console script: ``nnmpc-pretrain``). Steps:

1. Data: B parallel trajectories of the nominal plant (seeded), random initial angles within
   the joint limits and random initial speeds, random piecewise-constant voltages within
   ±V_max (log-uniform amplitude per trajectory and joint, random hold times), sampled at T. A guard keeps
   the angles inside the limits: when θ_i(k) + lookahead·Δθ_i(k) leaves the band
   [lower + margin, upper − margin], joint i gets a random voltage pushing it back.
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
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.io import write_json_atomic
from nnmpc.predictors.checkpoint import robot_signature, save_checkpoint
from nnmpc.predictors.joint_mlp import JointMLPPredictor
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
        link_masses: {link number: kg} changes to the plant (not the nominal robot).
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
    for link, mass in (link_masses or {}).items():
        plant.set_link_mass(link, mass)
    lo, hi = amplitude
    amp = vmax * lo * (hi / lo) ** torch.rand(n_traj, n, generator=g, dtype=f64)
    level = amp * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
    left = torch.randint(hold[0], hold[1] + 1, (n_traj, n), generator=g)
    thetas, volts = [theta], []
    prev = theta
    for _ in range(n_steps):
        expired = left <= 0
        new_level = amp * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
        level = torch.where(expired, new_level, level)
        left = torch.where(expired, torch.randint(hold[0], hold[1] + 1, (n_traj, n), generator=g), left)
        ahead = theta + lookahead * (theta - prev)
        push = amp * (0.5 + 0.5 * torch.rand(n_traj, n, generator=g, dtype=f64))
        v = torch.where(ahead > upper - limit_margin, -push, level)
        v = torch.where(ahead < lower + limit_margin, push, v)
        level = torch.where(v != level, v, level)  # a guard level is held like any other
        prev = theta
        theta = plant.step(v)
        left = left - 1
        thetas.append(theta)
        volts.append(v)
    return Trajectories(torch.stack(thetas, 1), torch.stack(volts, 1))


def one_step_pairs(data: Trajectories) -> tuple[torch.Tensor, ...]:
    """(θ(k), θ(k−1), V(k), θ(k+1)) for k = 1 … K−1, flattened: each (N·(K−1), n)."""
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
    multistep_horizon: int,
    multistep_weight: float,
    seed: int,
    log_every: int = 200,
) -> list[dict[str, float]]:
    """Adam on ½·mean one-step squared target error (+ weight × mean squared N-step rollout
    error), cosine learning-rate decay lr → lr_final. Returns the progress history."""
    g = torch.Generator().manual_seed(seed)
    dt = model.W1.dtype
    th, tp, v, nxt = (t.to(dt) for t in one_step_pairs(train))
    x = model.target_of(nxt, th)
    win = [t.to(dt) for t in horizon_windows(train, multistep_horizon)] if multistep_weight > 0 else []
    val_th, val_tp, val_v, val_nxt = (t.to(dt) for t in one_step_pairs(val))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(iterations, 1), eta_min=lr_final)
    m = th.shape[0]
    history = []
    t0 = time.perf_counter()
    for it in range(1, iterations + 1):
        if batch_size is None or batch_size >= m:
            idx = slice(None)
        else:
            idx = torch.randint(0, m, (batch_size,), generator=g)
        loss = 0.5 * (x[idx] - model.output(th[idx], tp[idx], v[idx])).pow(2).sum(-1).mean()
        if win:
            mw = win[0].shape[0]
            widx = slice(None) if batch_size is None or batch_size >= mw else torch.randint(
                0, mw, (batch_size,), generator=g
            )
            roll = model.rollout(win[0][widx], win[1][widx], win[2][widx])
            loss = loss + multistep_weight * 0.5 * (roll - win[3][widx]).pow(2).sum(-1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if it % log_every == 0 or it == iterations:
            with torch.no_grad():
                val_rmse = (model.step(val_th, val_tp, val_v) - val_nxt).pow(2).mean().sqrt()
            rec = {
                "iteration": it,
                "loss": float(loss),
                "val_one_step_rmse": float(val_rmse),
                "lr": float(sched.get_last_lr()[0]),
                "seconds": time.perf_counter() - t0,
            }
            history.append(rec)
            log.info(
                "iter %5d/%d  loss %.3e  val one-step RMSE %.3e rad  lr %.1e  %.0f s",
                it,
                iterations,
                rec["loss"],
                rec["val_one_step_rmse"],
                rec["lr"],
                rec["seconds"],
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


def pretrain(cfg: DictConfig, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Collect data, fit, evaluate, write checkpoint and metrics. Returns a summary dict with
    ``model``, ``metrics``, ``history``, ``checkpoint`` and ``metrics_path``."""
    torch.set_num_threads(int(cfg.torch_threads))
    torch.manual_seed(int(cfg.seed))
    out = Path(out_dir) if out_dir is not None else Path.cwd()
    robot = instantiate(cfg.robot)
    dc = cfg.data
    common = {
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
        target=str(cfg.model.target),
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
