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
"""

from __future__ import annotations

import argparse
import time

from _common import print_table, setup, write_json
from hydra import compose, initialize_config_dir

from nnmpc.cli import conf_dir
from nnmpc.predictors.joint_mlp import INPUTS, JointMLPPredictor
from nnmpc.rundir import register_resolvers
from train.pretrain import (
    _build_robot,
    auto_excitation,
    collect_trajectories,
    data_kwargs,
    evaluate,
    fit,
    input_scaling,
    split_by_kind,
)

HELD_OUT_SEED = 10_000


def measure(robot_name: str, options: list[str], iterations: int, lbfgs: int, multistep: int,
            n_val: int) -> list[dict[str, object]]:
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("pretrain", overrides=[f"robot={robot_name}"])
    robot = _build_robot(cfg)
    dc, T, H = cfg.data, float(cfg.sample_time), int(cfg.eval.horizon)
    kwargs = data_kwargs(dc, T, int(cfg.plant.substeps))
    if kwargs["excitation"] == "auto":
        kwargs["excitation"] = auto_excitation(robot)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", nargs="+", default=["panda", "ur5"])
    ap.add_argument("--inputs", nargs="+", default=list(INPUTS), choices=list(INPUTS))
    ap.add_argument("--iterations", type=int, default=2000)
    ap.add_argument("--lbfgs", type=int, default=200)
    ap.add_argument("--multistep", type=int, default=300)
    ap.add_argument("--n-val", type=int, default=100)
    args = ap.parse_args()
    setup(1)
    register_resolvers()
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
