"""Benchmark of the learned predictors (issue 3): prints tables, writes
benchmarks/results/predictors.json.

    python benchmarks/predictors.py            # ~3-4 min on one CPU thread

1. Pretrained joint predictor (the packaged checkpoint): one-step and 5-step RMSE per joint on 50
   held-out random-excitation trajectories (same excitation as pretraining, unseen seed), plus the
   same restricted to windows without a voltage switch (the paper's inputs cannot see V(k−1)).
   Bar: 5-step RMSE ≤ 0.02 rad for every joint.
2. Online adaptation after link 4's mass is raised by 2 kg: B robots under random excitation,
   the change at sample 40; at every sample the model adapts on the newest pair, then predicts
   5 steps ahead with the voltages actually applied next; 5-step RMSE over the 40 samples after
   the change, Lyapunov law vs SGD vs Adam vs frozen. Bar: Lyapunov ≤ ½ frozen.
3. Moving-object forecasters on the paper's sphere [50]–[51] and target [52]–[53], T = 0.5 s:
   maximum error over a 5-step horizon at each sample (paper Fig 20), median over samples
   100–400, NN vs constant velocity vs constant acceleration. Bar: NN < CV on both. Fit +
   forecast time per object per sample (bar ≤ 1 ms).
4. Joint-model rollout time (NMPC hot path): B = 1, H = 5, forward and forward + backward.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nnmpc.adaptation.lyapunov import make_adaptation  # noqa: E402
from nnmpc.io import write_json_atomic  # noqa: E402
from nnmpc.predictors.checkpoint import default_checkpoint_path, load_checkpoint  # noqa: E402
from nnmpc.predictors.moving_object import (  # noqa: E402
    ConstantAccelerationPredictor,
    ConstantVelocityPredictor,
    NNObjectPredictor,
    ObjectPredictor,
)
from nnmpc.robot import build_robot  # noqa: E402
from nnmpc.scenarios.trajectories import paper_sphere_center, paper_target  # noqa: E402
from train.pretrain import Trajectories, collect_trajectories, horizon_windows  # noqa: E402

T = 0.5
H = 5
F64 = torch.float64
# "pretraining": the checkpoint's own excitation (amplitude 3–100 % V_max log-uniform, holds
# 1–6 s); "slow": NMPC-like motions (amplitude 3–20 % V_max, holds 2–10 s).
EXCITATIONS: dict[str, dict[str, Any]] = {
    "pretraining": {},
    "slow": {"amplitude": (0.03, 0.2), "hold": (4, 20)},
}


def _data_kwargs(cfg: dict[str, Any]) -> dict[str, Any]:
    d = cfg["data"]
    return {
        "sample_time": float(cfg["sample_time"]),
        "substeps": int(cfg["plant"]["substeps"]),
        "hold": tuple(d["hold"]),
        "amplitude": tuple(d["amplitude"]),
        "init_fraction": float(d["init_fraction"]),
        "init_speed": float(d["init_speed"]),
        "limit_margin": float(d["limit_margin"]),
        "lookahead": float(d["lookahead"]),
    }


def _rmse(x: torch.Tensor, dims: tuple[int, ...]) -> list[float]:
    return x.pow(2).mean(dims).sqrt().tolist()


@torch.no_grad()
def joint_accuracy(
    robot: Any, cfg: dict[str, Any], excitation: dict[str, Any], n_traj: int = 50
) -> dict[str, Any]:
    model, _ = load_checkpoint(default_checkpoint_path(), robot, T)
    kwargs = {**_data_kwargs(cfg), **excitation}
    data = collect_trajectories(robot, n_traj, int(cfg["data"]["steps"]), 10_000, **kwargs)
    th, tp, volts, fut = horizon_windows(data, H)
    roll = model.rollout(th, tp, volts)
    err = roll - fut
    # windows where V(k−1) … V(k+H−1) is constant, per joint
    k_max = data.theta.shape[1] - 1
    prev_v = torch.cat([data.voltage[:, k - 1 : k] for k in range(1, k_max - H + 1)])
    seq = torch.cat([prev_v, volts], 1)
    steady = (seq == seq[:, :1]).all(1)  # (M, n)
    steady_rmse = [
        float(err[steady[:, i], -1, i].pow(2).mean().sqrt())
        if bool(steady[:, i].any())
        else math.nan
        for i in range(4)
    ]
    return {
        "excitation": {k: kwargs[k] for k in ("amplitude", "hold")},
        "n_trajectories": n_traj,
        "n_windows": int(err.shape[0]),
        "one_step_rmse": _rmse(err[:, 0], (0,)),
        "5_step_rmse": _rmse(err[:, -1], (0,)),
        "5_step_rmse_all_steps": _rmse(err, (0, 1)),
        "5_step_rmse_no_switch": steady_rmse,
        "no_switch_fraction": steady.float().mean(0).tolist(),
        "bar_rad": 0.02,
        "bar_met": bool(max(_rmse(err[:, -1], (0,))) <= 0.02),
    }


def _adapt_run(
    robot: Any, data: Trajectories, name: str, kw: dict[str, Any], change_at: int, window: int
) -> dict[str, Any]:
    b = data.n_traj
    model, _ = load_checkpoint(default_checkpoint_path(), robot, T, n_instances=b)
    opt = make_adaptation(name, model.output_parameters(), **kw)
    th, v = data.theta, data.voltage
    k_end = change_at + window
    errs, ete = [], []
    for k in range(1, k_end + 1):
        # θ(k+1) measured: adapt on the pair (θ(k), θ(k−1), V(k)) → θ(k+1)
        opt.zero_grad()
        loss = model.one_step_loss(th[:, k + 1], th[:, k], th[:, k - 1], v[:, k])
        loss.backward()
        opt.step()
        ete.append(float(2 * loss.detach()))  # EᵀE summed over instances (e = Γ here)
        if k + 1 >= change_at and k + 1 < k_end:
            # predict θ(k+2 … k+6) from θ(k+1), θ(k) with the voltages applied next
            with torch.no_grad():
                roll = model.rollout(th[:, k + 1], th[:, k], v[:, k + 1 : k + 1 + H])
            errs.append(roll[:, -1] - th[:, k + 1 + H])
    e = torch.stack(errs, 1)  # (B, window, n)
    return {
        "5_step_rmse": float(e.pow(2).mean().sqrt()),
        "5_step_rmse_per_joint": _rmse(e, (0, 1)),
        "mean_ete_after_change": sum(ete[change_at:]) / max(len(ete[change_at:]), 1) / b,
        "weights_finite": bool(torch.isfinite(model.w_out).all()),
    }


def adaptation(
    robot: Any, cfg: dict[str, Any], excitation: dict[str, Any], n_robots: int = 16
) -> dict[str, Any]:
    change_at, window = 40, 40
    kwargs = {**_data_kwargs(cfg), **excitation}
    steps = change_at + window + H + 2
    data = collect_trajectories(
        robot,
        n_robots,
        steps,
        20_000,
        link_masses={4: 0.3 + 2.0},
        mass_change_at=change_at,
        **kwargs,
    )
    arms = {
        "frozen": ("none", {}),
        "lyapunov": ("lyapunov", {"lam": 0.9, "eta": 0.01}),
        "sgd": ("sgd", {"lr": 0.05}),
        "adam": ("adam", {"lr": 1e-3}),
    }
    out: dict[str, Any] = {
        "excitation": {k: kwargs[k] for k in ("amplitude", "hold")},
        "n_robots": n_robots,
        "change_at_sample": change_at,
        "window_samples": window,
        "link4_mass_kg": [0.3, 2.3],
    }
    for label, (name, kw) in arms.items():
        out[label] = {
            "optimizer": name,
            **kw,
            **_adapt_run(robot, data, name, kw, change_at, window),
        }
    out["lyapunov_over_frozen"] = out["lyapunov"]["5_step_rmse"] / out["frozen"]["5_step_rmse"]
    out["bar_met"] = bool(out["lyapunov_over_frozen"] <= 0.5)
    return out


def _object_errors(
    pred: ObjectPredictor, traj: torch.Tensor, lo: int, hi: int
) -> tuple[float, float]:
    """Median over samples lo…hi of the max 5-step error; mean update+forecast time (s)."""
    errs, times = [], []
    for k in range(hi + 1):
        t0 = time.perf_counter()
        pred.update(traj[k])
        f = pred.forecast(H)
        times.append(time.perf_counter() - t0)
        if k >= lo:
            e = (f[0] - traj[k + 1 : k + 1 + H, 0]).norm(dim=-1)  # (H, n_obj)
            errs.append(e.amax(0))
    med = torch.stack(errs).median(0).values
    times.sort()
    return med.tolist(), times[len(times) // 2]


def objects() -> dict[str, Any]:
    lo, hi = 100, 400
    t = torch.arange(hi + H + 1, dtype=F64) * T
    traj = torch.stack([paper_sphere_center(t), paper_target(t)], 1).unsqueeze(1)  # (K, 1, 2, 3)
    out: dict[str, Any] = {"samples": [lo, hi], "horizon": H, "objects": ["sphere", "target"]}
    for name, pred in (
        ("nn", NNObjectPredictor()),
        ("const_velocity", ConstantVelocityPredictor()),
        ("const_accel", ConstantAccelerationPredictor()),
    ):
        med, tmed = _object_errors(pred, traj, lo, hi)
        out[name] = {
            "median_max_error_m": dict(zip(out["objects"], med, strict=True)),
            "time_per_object_ms": tmed / 2 * 1e3,
        }
    # timing of the NN alone, one object per predictor (the bar's unit)
    single = NNObjectPredictor()
    _, t1 = _object_errors(single, traj[:, :, :1].contiguous(), lo, hi)
    out["nn"]["time_single_object_ms"] = t1 * 1e3
    nn_e, cv_e = out["nn"]["median_max_error_m"], out["const_velocity"]["median_max_error_m"]
    out["bar_nn_beats_cv"] = bool(all(nn_e[o] < cv_e[o] for o in out["objects"]))
    out["bar_time_met"] = bool(max(t1, out["nn"]["time_per_object_ms"] / 1e3) <= 1e-3)
    return out


def rollout_timing(robot: Any) -> dict[str, float]:
    model, _ = load_checkpoint(default_checkpoint_path(), robot, T)
    th = torch.zeros(1, 4, dtype=F64)
    v = torch.zeros(1, H, 4, dtype=F64, requires_grad=True)

    def best(fn: Any, n: int = 300, r: int = 5) -> float:
        for _ in range(20):
            fn()
        out = math.inf
        for _ in range(r):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            out = min(out, (time.perf_counter() - t0) / n)
        return out * 1e6

    def fwd() -> None:
        with torch.no_grad():
            model.rollout(th, th, v)

    def fwd_bwd() -> None:
        model.rollout(th, th, v).sum().backward()

    return {"forward_us": best(fwd), "forward_backward_us": best(fwd_bwd)}


def main() -> dict[str, Any]:
    torch.set_num_threads(1)
    robot = build_robot()
    ckpt = torch.load(default_checkpoint_path(), weights_only=True)
    cfg = ckpt["config"]
    t0 = time.perf_counter()
    res: dict[str, Any] = {"checkpoint": str(default_checkpoint_path().relative_to(ROOT))}
    res["joint_predictor"] = {k: joint_accuracy(robot, cfg, x) for k, x in EXCITATIONS.items()}
    res["adaptation"] = {k: adaptation(robot, cfg, x) for k, x in EXCITATIONS.items()}
    res["object_predictor"] = objects()
    res["rollout_timing"] = rollout_timing(robot)
    res["seconds"] = time.perf_counter() - t0
    res["torch"] = torch.__version__
    res["threads"] = torch.get_num_threads()

    for exc, jp in res["joint_predictor"].items():
        print(f"\n== Pretrained joint predictor, {exc} excitation {jp['excitation']}: ==")
        print(f"   RMSE per joint (rad), {jp['n_trajectories']} held-out trajectories")
        print(f"{'':28}" + "".join(f"{'joint ' + str(i + 1):>10}" for i in range(4)))
        for key, label in (
            ("one_step_rmse", "1-step"),
            ("5_step_rmse", "5-step (θ̂(k+5))"),
            ("5_step_rmse_all_steps", "5-step (all 5 steps)"),
            ("5_step_rmse_no_switch", "5-step, no voltage switch"),
        ):
            print(f"{label:28}" + "".join(f"{x:10.4f}" for x in jp[key]))
        print(f"bar 5-step <= 0.02 rad every joint: {'met' if jp['bar_met'] else 'NOT met'}")

    for exc, ad in res["adaptation"].items():
        print(f"\n== Adaptation after +2 kg on link 4, {exc} excitation: ==")
        print(f"   5-step RMSE over the {ad['window_samples']} samples after the change (rad)")
        print(f"{'':10}{'all':>9}" + "".join(f"{'j' + str(i + 1):>9}" for i in range(4)))
        for arm in ("frozen", "lyapunov", "sgd", "adam"):
            a = ad[arm]
            row = "".join(f"{x:9.4f}" for x in a["5_step_rmse_per_joint"])
            print(f"{arm:10}{a['5_step_rmse']:9.4f}" + row)
        print(
            f"Lyapunov / frozen = {ad['lyapunov_over_frozen']:.3f}  "
            f"(bar <= 0.5: {'met' if ad['bar_met'] else 'NOT met'})"
        )

    ob = res["object_predictor"]
    print("\n== Object forecasters: median over samples 100-400 of max 5-step error (m) ==")
    print(f"{'':16}{'sphere':>10}{'target':>10}{'ms/object':>11}")
    for name in ("nn", "const_velocity", "const_accel"):
        e = ob[name]["median_max_error_m"]
        print(
            f"{name:16}{e['sphere']:10.5f}{e['target']:10.5f}{ob[name]['time_per_object_ms']:11.3f}"
        )
    print(
        f"NN beats CV on both: {ob['bar_nn_beats_cv']}; NN fit+forecast, one object: "
        f"{ob['nn']['time_single_object_ms']:.3f} ms (bar <= 1 ms: {ob['bar_time_met']})"
    )
    rt = res["rollout_timing"]
    print(
        f"\nJoint-model rollout B=1 H=5: forward {rt['forward_us']:.0f} us, "
        f"forward+backward {rt['forward_backward_us']:.0f} us"
    )
    out = ROOT / "benchmarks" / "results" / "predictors.json"
    write_json_atomic(out, res)
    print(f"\nwritten {out.relative_to(ROOT)} ({res['seconds']:.0f} s)")
    return res


if __name__ == "__main__":
    main()
