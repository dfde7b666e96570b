"""Which joint-MLP inputs for torque-driven arms (issue 12, item 5): prints a table, writes
benchmarks/results/arm_models.json.

    .venv/bin/python benchmarks/arm_models.py                      # Panda and UR5, every option
    .venv/bin/python benchmarks/arm_models.py --robots panda --inputs all+prev paper+prev_voltage

For each robot and each ``model.inputs`` option (``paper``: (θ, Δθ, u_i(k)); ``paper+prev_voltage``:
+ u_i(k−1); ``all``: (θ, Δθ, u(k)); ``all+prev``: + u(k−1)) one model is fitted on the same
excitation data (``conf/pretrain.yaml`` with ``robot=NAME``: its data settings, the robot's sample
time and horizon), with a shortened schedule that is the same for every option (``--iterations``
Adam steps and ``--lbfgs`` L-BFGS iterations on the one-step loss, ``--multistep`` Adam steps on the
rollout loss), and evaluated on held-out trajectories of another seed: one-step and N_P-step
RMSE per joint (rad; N_P the robot's horizon), and the mean over joints. The packaged checkpoints
are trained with the full schedule of ``conf/pretrain.yaml``; this script compares the options.

``--hybrid`` (issue 20) measures instead, on held-out trajectories of the data settings of
``conf/pretrain.yaml`` (computed-torque PD tracking of random joint references over ±1 rad around
θ0, another seed), the 1-step and N_P-step joint prediction errors (RMSE per joint, mean over joints
and the worst joint, rad) of the packaged checkpoint (``learned``), of ``model=hybrid``
(``substeps`` 1 and 2), and of the hybrid on a mismatched plant (a payload at the flange, viscous
friction and armature scaled) without and with the Lyapunov law adapting the residual along each
trajectory (one instance per trajectory, λ = 0.9, η = 0.01; the N_P-step prediction from every
sample uses the weights adapted up to it), plus the hybrid's velocity estimate against the plant's
true θ̇ (shooting, and the backward difference (θ(k) − θ(k−1))/T beside it):

    .venv/bin/python benchmarks/arm_models.py --hybrid                  # Panda and UR5

``--solve-ratio`` runs ``experiment=ROBOT_path`` (shortened) with ``model=learned`` and
``model=hybrid`` alternately in one process (same solver, cost and settings) and prints the median
solve times and their ratio (the bar: within 3×).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from typing import Any

from _common import print_table, setup, write_json
from hydra import compose, initialize_config_dir

from nnmpc.cli import conf_dir
from nnmpc.estimation.input_offset import solve_input_offset
from nnmpc.predictors.joint_mlp import INPUTS, JointMLPPredictor
from nnmpc.rundir import register_resolvers
from train.config import data_kwargs
from train.data import auto_excitation, collect_trajectories, input_scaling, split_by_kind
from train.fit import evaluate, fit
from train.pretrain import _build_robot

HELD_OUT_SEED = 10_000


def _setup(robot_name: str):
    """The pretraining config of an arm, the robot, its data settings, T, the evaluation horizon
    and the trajectory-collection arguments."""
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("pretrain", overrides=[f"robot={robot_name}"])
    robot = _build_robot(cfg)
    dc, T, H = cfg.data, float(cfg.sample_time), int(cfg.eval.horizon)
    kwargs = data_kwargs(dc, T, int(cfg.plant.substeps))
    if kwargs["excitation"] == "auto":
        kwargs["excitation"] = auto_excitation(robot)
    return cfg, robot, dc, T, H, kwargs


def measure(robot_name: str, options: list[str], iterations: int, lbfgs: int, multistep: int,
            n_val: int) -> list[dict[str, object]]:
    cfg, robot, dc, T, H, kwargs = _setup(robot_name)
    t0 = time.perf_counter()
    data = collect_trajectories(robot, int(dc.n_train) + int(dc.n_val), int(dc.steps), int(cfg.seed), **kwargs)
    train, _ = split_by_kind(data, kwargs["kinds"], int(dc.n_val), int(cfg.seed) + 1)
    held_out = collect_trajectories(robot, n_val, int(dc.steps), HELD_OUT_SEED, **kwargs)
    print(f"{robot_name}: {train.n_traj} training and {held_out.n_traj} held-out trajectories x {int(dc.steps)} "
          f"samples, T = {T:g} s, excitation {kwargs['excitation']} ({time.perf_counter() - t0:.0f} s)", flush=True)
    rows = []
    for inputs in options:
        offset, scale = input_scaling(train, inputs)  # type: ignore[arg-type]
        model = JointMLPPredictor(n_joints=robot.n_joints, hidden=int(cfg.model.hidden), target=str(cfg.model.target),
                                  inputs=inputs, in_offset=offset, in_scale=scale, dtype=getattr(__import__("torch"),
                                  str(cfg.model.dtype)), generator=__import__("torch").Generator().manual_seed(2))
        t0 = time.perf_counter()
        fit(model, train, held_out, iterations=iterations, lr=float(cfg.train.lr), lr_final=float(cfg.train.lr_final),
            batch_size=int(cfg.train.batch_size), lbfgs_iterations=lbfgs, multistep_iterations=multistep,
            multistep_lr=float(cfg.train.multistep_lr), multistep_horizon=H,
            multistep_weight=float(cfg.train.multistep_weight), seed=3, log_every=10**9)
        seconds = time.perf_counter() - t0
        met = evaluate(model, held_out, H)
        one, multi = met["one_step_rmse"], met[f"{H}_step_rmse"]
        rows.append({"robot": robot_name, "inputs": inputs, "n_in": model.n_inputs,
                     "one_step_mean": sum(one) / len(one), f"N_P_step_mean (N_P={H})": sum(multi) / len(multi),
                     "one_step": [round(x, 5) for x in one], "N_P_step": [round(x, 4) for x in multi],
                     "fit_s": round(seconds, 1)})
        print(f"  {inputs:20s} 1-step {sum(one) / len(one):.2e}  {H}-step {sum(multi) / len(multi):.2e} rad "
              f"(mean over joints; fit {seconds:.0f} s)", flush=True)
    return rows


MISMATCH = {"payload": 1.0, "friction": 1.5, "armature": 1.2}  # kg at the last link; factors


def _stats(err: Any) -> dict[str, object]:
    """RMSE per joint of errors (M, n) rad, their mean and the worst joint."""
    rmse = err.pow(2).mean(0).sqrt()
    return {"mean": float(rmse.mean()), "max": float(rmse.max()), "per_joint": [round(float(x), 5) for x in rmse]}


def _prediction_errors(model, data, horizon: int, adapt: bool = False, disturbance: str | None = None
                       ) -> dict[str, object]:
    """1-step and ``horizon``-step errors of ``model`` on ``data`` (windows from k = 1); with
    ``adapt``, the Lyapunov law adapts ``model`` (one instance per trajectory) before each window;
    with ``disturbance="input"`` the input offset that reproduces the last transition, with
    ``"residual"`` the output offset θ(k) − θ̂(k) of the last transition (both estimated with the
    weights in force before adapting, as the controller's ``weights: prior``), is held over it."""
    import torch

    from nnmpc.adaptation.lyapunov import LyapunovOptimizer

    th, u = data.theta, data.u
    k_max = th.shape[1] - 1
    one, multi = [], []
    opt = LyapunovOptimizer([model.w_out], lam=0.9, eta=0.01) if adapt else None
    offset = None
    for k in range(1, k_max):
        if disturbance == "input" and k >= 2:
            offset = solve_input_offset(model, th[:, k], th[:, k - 1], th[:, k - 2], u[:, k - 1], u[:, k - 2],
                                            start=offset, bound=model.robot.u_max)
        elif disturbance == "residual" and k >= 2:
            with torch.no_grad():
                offset = th[:, k] - model.output(th[:, k - 1], th[:, k - 2], u[:, k - 1], u[:, k - 2])
        if opt is not None and k >= 2:  # learn from the transition θ(k−1) → θ(k)
            opt.zero_grad()
            model.one_step_loss(th[:, k], th[:, k - 1], th[:, k - 2], u[:, k - 1], u[:, k - 2]).backward()
            opt.step()
        offsets = {} if offset is None else {"input_offset" if disturbance == "input" else "offset": offset}
        with torch.no_grad():
            steps = min(horizon, k_max - k)
            pred = model.rollout(th[:, k], th[:, k - 1], u[:, k:k + steps], u[:, k - 1], **offsets)
            one.append(pred[:, 0] - th[:, k + 1])
            if steps == horizon:
                multi.append(pred[:, -1] - th[:, k + horizon])
    return {"one_step": _stats(torch.cat(one)), "N_P_step": _stats(torch.cat(multi))}


def _velocity_errors(robot, model, seed: int, n_traj: int = 32, steps: int = 30) -> dict[str, object]:
    """θ̇ estimate errors (rad/s, RMSE per joint) of the shooting and of the backward difference
    against the plant's θ̇, under piecewise random torques of 3 % of u_max from random states."""
    import torch

    from nnmpc.robot import Plant

    g = torch.Generator().manual_seed(seed)
    n = robot.n_joints
    f64 = torch.float64
    plant = Plant(robot, batch_size=n_traj)
    theta0 = torch.tensor(robot.run_defaults["theta0"], dtype=f64)
    vmax = robot.description.velocity_limits.double()
    plant.reset(theta0 + 0.5 * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1),
                0.1 * vmax * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1))
    th, vel, us = [plant.theta.clone()], [plant.theta_dot.clone()], []
    u = torch.zeros(n_traj, n, dtype=f64)
    for k in range(steps):
        if k % 4 == 0:
            u = 0.03 * robot.u_max * (2 * torch.rand(n_traj, n, generator=g, dtype=f64) - 1)
        us.append(u)
        th.append(plant.step(u))
        vel.append(plant.theta_dot.clone())
    shoot, diff = [], []
    for k in range(1, steps + 1):
        shoot.append(model.velocity(th[k], th[k - 1], us[k - 1]) - vel[k])
        diff.append((th[k] - th[k - 1]) / plant.sample_time - vel[k])
    return {"shooting": _stats(torch.cat(shoot)), "backward_difference": _stats(torch.cat(diff))}


def measure_hybrid(robot_name: str, n_val: int, whole_band: bool = False) -> list[dict[str, object]]:
    from nnmpc.predictors.checkpoint import load_checkpoint, robot_checkpoint_path
    from nnmpc.predictors.hybrid import HybridPredictor
    from nnmpc.robot.arm import build_robot

    cfg, robot, dc, T, H, kwargs = _setup(robot_name)
    if whole_band:  # references and starts anywhere inside the joint limits' guard band, not θ0 ± spread
        kwargs["feedback"] = dataclasses.replace(kwargs["feedback"], spread=None)
    t0 = time.perf_counter()
    nominal = collect_trajectories(robot, n_val, int(dc.steps), HELD_OUT_SEED, **kwargs)
    d = robot.description
    base = robot.friction.viscous.tolist(), robot.actuator.armature.tolist()
    plant_robot = build_robot(robot_name, friction={"D_v": [x * MISMATCH["friction"] for x in base[0]]},
                              actuator={"armature": [x * MISMATCH["armature"] for x in base[1]]})
    payload = {d.n_joints: float(robot.link_masses[-1]) + MISMATCH["payload"]}
    mismatched = collect_trajectories(plant_robot, n_val, int(dc.steps), HELD_OUT_SEED + 1, link_masses=payload,
                                      **kwargs)
    print(f"{robot_name}: {n_val} held-out trajectories x {int(dc.steps)} samples, T = {T:g} s, N_P = {H} "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    learned, _ = load_checkpoint(robot_checkpoint_path(robot), robot, T)
    rows = []

    def row(name: str, plant: str, out: dict[str, object], seconds: float) -> None:
        one, multi = out["one_step"], out["N_P_step"]  # type: ignore[index]
        rows.append({"robot": robot_name, "model": name, "plant": plant, "one_step_mean": one["mean"],
                     "one_step_max": one["max"], "N_P_step_mean": multi["mean"], "N_P_step_max": multi["max"],
                     "one_step": one["per_joint"], "N_P_step": multi["per_joint"], "s": round(seconds, 1)})
        print(f"  {name:28s} {plant:10s} 1-step {one['mean']:.2e} (max {one['max']:.2e})  {H}-step "
              f"{multi['mean']:.2e} (max {multi['max']:.2e}) rad  ({seconds:.0f} s)", flush=True)

    def timed(fn):
        t = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t

    out, sec = timed(lambda: _prediction_errors(learned, nominal, H))
    row("learned", "nominal", out, sec)
    out, sec = timed(lambda: _prediction_errors(learned, mismatched, H))
    row("learned", "mismatched", out, sec)
    hybrid = HybridPredictor(robot, T)
    out, sec = timed(lambda: _prediction_errors(hybrid, nominal, H))
    row("hybrid", "nominal", out, sec)
    out, sec = timed(lambda: _prediction_errors(HybridPredictor(robot, T, substeps=2), nominal, H))
    row("hybrid substeps=2", "nominal", out, sec)
    out, sec = timed(lambda: _prediction_errors(hybrid, mismatched, H))
    row("hybrid", "mismatched", out, sec)
    for adapt, dist, name in ((True, None, "hybrid lyapunov"), (False, "input", "hybrid input offset"),
                              (True, "input", "hybrid lyapunov + input offset"),
                              (True, "residual", "hybrid lyapunov + output offset")):
        model = HybridPredictor(robot, T, n_instances=n_val)
        out, sec = timed(lambda m=model, a=adapt, d=dist: _prediction_errors(m, mismatched, H, adapt=a,
                                                                          disturbance=d))
        row(name, "mismatched", out, sec)
    vel = _velocity_errors(robot, hybrid, HELD_OUT_SEED + 2)
    print(f"  velocity estimate: shooting {vel['shooting']['mean']:.2e} rad/s "  # type: ignore[index]
          f"(max joint {vel['shooting']['max']:.2e}), backward difference "  # type: ignore[index]
          f"{vel['backward_difference']['mean']:.2e} (max joint {vel['backward_difference']['max']:.2e})",  # type: ignore[index]
          flush=True)
    rows.append({"robot": robot_name, "model": "velocity estimate (rad/s)", "plant": "nominal",
                 "one_step_mean": vel["shooting"]["mean"], "one_step_max": vel["shooting"]["max"],  # type: ignore[index]
                 "N_P_step_mean": None, "N_P_step_max": None, "velocity": vel})
    return rows


def solve_ratio(robot_name: str, duration: float, rounds: int) -> dict[str, object]:
    """Median solve ms of the learned and the hybrid model on ``ROBOT_path``, alternated in this
    process ``rounds`` times; the ratio of the medians over all rounds."""
    import statistics

    import nnmpc

    times: dict[str, list[float]] = {"learned": [], "hybrid": []}
    for _ in range(rounds):
        for model in times:
            res = nnmpc.run([f"experiment={robot_name}_path", f"model={model}", f"scenario.duration={duration}",
                             "logger.enabled=false", "progress=false", "adaptation=none", "disturbance=none"])
            times[model].append(float(res.metrics["solve_time_ms"]["median"]))
            print(f"  {robot_name} {model}: median solve {times[model][-1]:.1f} ms", flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"robot": robot_name, "learned_ms": med["learned"], "hybrid_ms": med["hybrid"],
            "ratio": med["hybrid"] / med["learned"], "rounds": times}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", nargs="+", default=["panda", "ur5"])
    ap.add_argument("--inputs", nargs="+", default=list(INPUTS), choices=list(INPUTS))
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--lbfgs", type=int, default=200)
    ap.add_argument("--multistep", type=int, default=300)
    ap.add_argument("--n-val", type=int, default=100)
    ap.add_argument("--hybrid", action="store_true", help="the hybrid model's prediction errors (issue 20)")
    ap.add_argument("--whole-band", action="store_true",
                    help="--hybrid: joint references anywhere inside the limits (not theta0 +- data.feedback.spread)")
    ap.add_argument("--solve-ratio", action="store_true", help="hybrid against learned solve time, one process")
    ap.add_argument("--duration", type=float, default=8.0, help="--solve-ratio: scenario duration, s")
    ap.add_argument("--rounds", type=int, default=2, help="--solve-ratio: alternations")
    args = ap.parse_args()
    setup(1)
    register_resolvers()
    if args.solve_ratio:
        out = [solve_ratio(name, args.duration, args.rounds) for name in args.robots]
        print_table(out, ["robot", "learned_ms", "hybrid_ms", "ratio"])
        path = write_json("arm_models_solve_ratio", {"settings": vars(args), "rows": out})
        print(f"\nJSON: {path}")
        return
    if args.hybrid:
        rows = []
        for name in args.robots:
            rows += measure_hybrid(name, args.n_val, args.whole_band)
        print()
        print_table(rows, ["robot", "model", "plant", "one_step_mean", "one_step_max", "N_P_step_mean",
                           "N_P_step_max"])
        name = "arm_models_hybrid" + ("_whole_band" if args.whole_band else "")
        path = write_json(name, {"settings": vars(args), "mismatch": MISMATCH, "rows": rows})
        print(f"\nJSON: {path}")
        return
    rows = []
    for name in args.robots:
        rows += measure(name, args.inputs, args.iterations, args.lbfgs, args.multistep, args.n_val)
    print()
    cols = ["robot", "inputs", "n_in", "one_step_mean", next(k for k in rows[0] if k.startswith("N_P_step_mean")),
            "fit_s"]
    print_table(rows, cols)
    for r in rows:
        print(f"{r['robot']:6s} {r['inputs']:20s} 1-step {r['one_step']}  N_P-step {r['N_P_step']}")
    path = write_json("arm_models", {"settings": vars(args), "rows": rows})
    print(f"\nJSON: {path}")


if __name__ == "__main__":
    main()
