"""Benchmark of the learned predictors (issue 3): prints tables, writes
benchmarks/results/predictors.json.

    python benchmarks/predictors.py            # ~1 min on one CPU thread

Both packaged joint predictors are measured: ``paper4dof.pt`` (the default) and
``paper4dof_paper_inputs.pt`` (the paper's 9 inputs), whatever their inputs are.

1. Joint-predictor accuracy: one-step and 5-step RMSE per joint on 50 held-out trajectories of
   each excitation kind of ``train.data.collect_trajectories`` (unseen seed; fixed settings,
   the same for every checkpoint: amplitude 3–100 % V_max log-uniform, piecewise holds 1–6 s,
   θ(0) in 80 % of the limits): ``piecewise`` (the random excitation of docs/model.md#pretraining), ``per_sample`` (a
   new random voltage every sample, as an NMPC that re-plans every sample), ``random_walk``,
   ``bang_bang``, ``dither``; plus, when ``benchmarks/results/solver_s2_states.pt`` exists
   (``python benchmarks/solver.py`` writes it), the 219-sample closed-loop trajectory of the
   oracle NMPC on scenario S2 with the voltages it applied, and those closed-loop states under
   random plans (:func:`s2_random_plans`: voltage choices off the training distribution, as
   the NMPC explores). Bar: 5-step RMSE ≤ 0.02 rad for every joint (on ``piecewise``).
2. Online adaptation after link 4's mass is raised by 2 kg: B = 16 robots, the change at sample
   40; at every sample the model adapts on the newest pair, then predicts 5 steps ahead with the
   voltages actually applied next; 5-step RMSE over the 40 samples after the change, Lyapunov
   law vs SGD vs Adam vs frozen, for the ``piecewise``, ``per_sample`` and a slow
   (NMPC-like: amplitude 3–20 %, holds 2–10 s) piecewise excitation. Bar: Lyapunov ≤ ½ frozen.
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

from nnmpc.adaptation import make_adaptation  # noqa: E402
from nnmpc.io import write_json_atomic  # noqa: E402
from nnmpc.predictors.checkpoint import (  # noqa: E402
    DEFAULT_NAME,
    PAPER_INPUTS_NAME,
    load_checkpoint,
    packaged_checkpoint_path,
)
from nnmpc.predictors.joint_mlp import JointMLPPredictor  # noqa: E402
from nnmpc.predictors.moving_object import (  # noqa: E402
    ConstantAccelerationPredictor,
    ConstantVelocityPredictor,
    NNObjectPredictor,
    ObjectPredictor,
)
from nnmpc.robot import Plant, build_robot  # noqa: E402
from nnmpc.scenarios.trajectories import paper_sphere_center, paper_target  # noqa: E402
from train.data import (  # noqa: E402
    EXCITATION_KINDS,
    Trajectories,
    collect_trajectories,
    horizon_windows,
)

T = 0.5
H = 5
F64 = torch.float64
N_TRAJ, STEPS, SEED = 50, 120, 10_000
S2_STATES = ROOT / "benchmarks" / "results" / "solver_s2_states.pt"
CHECKPOINTS = {"default": DEFAULT_NAME, "paper_inputs": PAPER_INPUTS_NAME}
# held-out data settings, fixed here so that every checkpoint meets the same data
DATA: dict[str, Any] = {
    "sample_time": T,
    "substeps": 10,
    "hold": (2, 12),
    "amplitude": (0.03, 1.0),
    "walk_step": (0.05, 0.5),
    "switch_prob": (0.2, 1.0),
    "init_fraction": 0.8,
    "init_speed": 0.3,
    "limit_margin": 0.35,
    "lookahead": 4.0,
}
ADAPT_EXCITATIONS: dict[str, dict[str, Any]] = {
    "piecewise": {"kinds": "piecewise"},
    "per_sample": {"kinds": "per_sample"},
    "slow": {"kinds": "piecewise", "amplitude": (0.03, 0.2), "hold": (4, 20)},
}


def _rmse(x: torch.Tensor, dims: tuple[int, ...]) -> list[float]:
    return x.pow(2).mean(dims).sqrt().tolist()


def _load(name: str, robot: Any, n_instances: int = 1) -> JointMLPPredictor:
    model, _ = load_checkpoint(packaged_checkpoint_path(name), robot, T, n_instances=n_instances)
    return model


def held_out_sets(robot: Any) -> dict[str, Trajectories]:
    """50 trajectories of every excitation kind (one batch), and the S2 closed loop if recorded."""
    data = collect_trajectories(
        robot,
        N_TRAJ * len(EXCITATION_KINDS),
        STEPS,
        SEED,
        kinds=dict.fromkeys(EXCITATION_KINDS, 1.0),
        **DATA,
    )
    sets = {kind: data.of_kind(kind) for kind in EXCITATION_KINDS}
    if S2_STATES.exists():
        s = torch.load(S2_STATES, weights_only=True)
        # the solver benchmark's warm start at sample k+1 is the plan solved at k, whose first
        # voltage was applied over [k, k+1)
        k = s["theta"].shape[0] - 1
        sets["s2_closed_loop"] = Trajectories(s["theta"][None, :k], s["warm"][None, 1:k, 0])
        sets["s2_random_plans"] = s2_random_plans(robot, s)
    return sets


def s2_random_plans(robot: Any, s: dict[str, torch.Tensor], per_state: int = 8) -> Trajectories:
    """Closed-loop states with voltages the NMPC might pick: every recorded S2 state k ≥ 1 (true
    θ(k−1), θ(k), θ̇(k), and V(k−1) as applied) with ``per_state`` random 5-step plans, uniform in
    ±V_max, half of them held after 2 steps (N_C = 2), simulated on the nominal plant.
    Trajectories of 7 samples: θ(k−1), θ(k), θ(k+1…k+5); voltages V(k−1), V(k…k+4)."""
    g = torch.Generator().manual_seed(7)
    idx = torch.arange(1, s["theta"].shape[0]).repeat_interleave(per_state)
    m = idx.numel()
    plan = robot.v_max * (2 * torch.rand(m, H, 4, generator=g, dtype=F64) - 1)
    held = torch.rand(m, generator=g) < 0.5
    plan[held, 2:] = plan[held, 1:2]
    plant = Plant(robot, sample_time=T, substeps=10, batch_size=m, dtype=F64)
    plant.reset(s["theta"][idx], s["theta_dot"][idx])
    theta = [s["theta_prev"][idx], s["theta"][idx]] + [plant.step(plan[:, j]) for j in range(H)]
    volts = torch.cat([s["warm"][idx, 0].unsqueeze(1), plan], 1)
    return Trajectories(torch.stack(theta, 1), volts)


@torch.no_grad()
def joint_accuracy(model: JointMLPPredictor, data: Trajectories) -> dict[str, Any]:
    w = horizon_windows(data, H)
    err = model.rollout(w.theta, w.theta_prev, w.inputs, w.u_prev) - w.future
    # windows where V(k−1) … V(k+H−1) is constant, per joint
    seq = torch.cat([w.u_prev.unsqueeze(1), w.inputs], 1)
    steady = (seq == seq[:, :1]).all(1)  # (M, n)
    steady_rmse = [
        float(e[s].pow(2).mean().sqrt()) if bool(s.any()) else math.nan
        for e, s in zip(err[:, -1].unbind(-1), steady.unbind(-1), strict=True)
    ]
    five = _rmse(err[:, -1], (0,))
    return {
        "n_trajectories": data.n_traj,
        "n_windows": int(err.shape[0]),
        "one_step_rmse": _rmse(err[:, 0], (0,)),
        "5_step_rmse": five,
        "5_step_rmse_all_steps": _rmse(err, (0, 1)),
        "5_step_rmse_no_switch": steady_rmse,
        "no_switch_fraction": steady.double().mean(0).tolist(),
        "bar_rad": 0.02,
        "bar_met": bool(max(five) <= 0.02),
    }


def _adapt_run(
    robot: Any,
    ckpt: str,
    data: Trajectories,
    name: str,
    kw: dict[str, Any],
    change_at: int,
    window: int,
) -> dict[str, Any]:
    b = data.n_traj
    model = _load(ckpt, robot, n_instances=b)
    opt = make_adaptation(name, model.adaptable_parameters(), **kw)
    th, v = data.theta, data.u
    k_end = change_at + window
    errs, ete = [], []
    for k in range(1, k_end + 1):
        # θ(k+1) measured: adapt on the pair (θ(k), θ(k−1), V(k), V(k−1)) → θ(k+1)
        opt.zero_grad()
        loss = model.one_step_loss(th[:, k + 1], th[:, k], th[:, k - 1], v[:, k], v[:, k - 1])
        loss.backward()
        opt.step()
        ete.append(float(2 * loss.detach()))  # EᵀE summed over instances (e = Γ here)
        if k + 1 >= change_at and k + 1 < k_end:
            # predict θ(k+2 … k+6) from θ(k+1), θ(k) with the voltages applied next
            with torch.no_grad():
                roll = model.rollout(th[:, k + 1], th[:, k], v[:, k + 1 : k + 1 + H], v[:, k])
            errs.append(roll[:, -1] - th[:, k + 1 + H])
    e = torch.stack(errs, 1)  # (B, window, n)
    return {
        "5_step_rmse": float(e.pow(2).mean().sqrt()),
        "5_step_rmse_per_joint": _rmse(e, (0, 1)),
        "mean_ete_after_change": sum(ete[change_at:]) / max(len(ete[change_at:]), 1) / b,
        "weights_finite": bool(torch.isfinite(model.w_out).all()),
    }


def adaptation(robot: Any, ckpt: str, excitation: dict[str, Any], n_robots: int = 16) -> dict:
    change_at, window = 40, 40
    kwargs = {**DATA, **excitation}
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
        "excitation": {k: kwargs[k] for k in ("kinds", "amplitude", "hold")},
        "n_robots": n_robots,
        "change_at_sample": change_at,
        "window_samples": window,
        "link4_mass_kg": [0.3, 2.3],
    }
    for label, (name, kw) in arms.items():
        run = _adapt_run(robot, ckpt, data, name, kw, change_at, window)
        out[label] = {"optimizer": name, **kw, **run}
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


def rollout_timing(model: JointMLPPredictor) -> dict[str, float]:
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
            model.rollout(th, th, v, th)

    def fwd_bwd() -> None:
        model.rollout(th, th, v, th).sum().backward()

    return {"forward_us": best(fwd), "forward_backward_us": best(fwd_bwd)}


def _print_results(res: dict[str, Any]) -> None:
    joints = "".join(f"{'joint ' + str(i + 1):>10}" for i in range(4))
    for label, ck in res["checkpoints"].items():
        print(
            f"\n== Joint predictor {label}: {ck['file']} "
            f"(inputs={ck['inputs']}, target={ck['target']}) =="
        )
        print(f"   5-step RMSE per joint (rad), {N_TRAJ} held-out trajectories per kind")
        print(f"{'':26}{joints}{'1-step worst':>13}")
        for kind, jp in ck["accuracy"].items():
            row = "".join(f"{x:10.4f}" for x in jp["5_step_rmse"])
            print(f"{kind:26}{row}{max(jp['one_step_rmse']):13.4f}")
        pw = ck["accuracy"]["piecewise"]
        met = "met" if pw["bar_met"] else "NOT met"
        print(f"bar 5-step <= 0.02 rad every joint (piecewise): {met}")
        for exc, ad in ck["adaptation"].items():
            print(
                f"   adaptation after +2 kg on link 4, {exc} excitation: 5-step RMSE over the "
                f"{ad['window_samples']} samples after the change (rad)"
            )
            print(f"{'':10}{'all':>9}" + "".join(f"{'j' + str(i + 1):>9}" for i in range(4)))
            for arm in ("frozen", "lyapunov", "sgd", "adam"):
                a = ad[arm]
                row = "".join(f"{x:9.4f}" for x in a["5_step_rmse_per_joint"])
                print(f"{arm:10}{a['5_step_rmse']:9.4f}" + row)
            print(
                f"Lyapunov / frozen = {ad['lyapunov_over_frozen']:.3f}  "
                f"(bar <= 0.5: {'met' if ad['bar_met'] else 'NOT met'})"
            )
        rt = ck["rollout_timing"]
        print(
            f"rollout B=1 H=5: forward {rt['forward_us']:.0f} us, "
            f"forward+backward {rt['forward_backward_us']:.0f} us"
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


def main() -> dict[str, Any]:
    torch.set_num_threads(1)
    robot = build_robot()
    t0 = time.perf_counter()
    sets = held_out_sets(robot)
    res: dict[str, Any] = {
        "held_out": {"n_trajectories": N_TRAJ, "steps": STEPS, "seed": SEED, **DATA},
        "checkpoints": {},
    }
    for label, name in CHECKPOINTS.items():
        model = _load(name, robot)
        raw = torch.load(packaged_checkpoint_path(name), weights_only=True)
        res["checkpoints"][label] = {
            "file": str(packaged_checkpoint_path(name).relative_to(ROOT)),
            "inputs": model.inputs,
            "target": model.target,
            "training_data": raw["config"].get("data", {}),
            "accuracy": {kind: joint_accuracy(model, d) for kind, d in sets.items()},
            "adaptation": {k: adaptation(robot, name, x) for k, x in ADAPT_EXCITATIONS.items()},
            "rollout_timing": rollout_timing(model),
        }
    res["object_predictor"] = objects()
    res["seconds"] = time.perf_counter() - t0
    res["torch"] = torch.__version__
    res["threads"] = torch.get_num_threads()
    _print_results(res)
    out = ROOT / "benchmarks" / "results" / "predictors.json"
    write_json_atomic(out, res)
    print(f"\nwritten {out.relative_to(ROOT)} ({res['seconds']:.0f} s)")
    return res


if __name__ == "__main__":
    main()
