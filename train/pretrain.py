"""Offline pretraining of the joint predictor on excitation data of the nominal plant (docs/model.md#pretraining).

    python -m train.pretrain                      # checkpoint in the Hydra run dir
    python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt
    python -m train.pretrain model.inputs=paper \
        output.checkpoint=nnmpc/predictors/checkpoints/paper4dof_paper_inputs.pt

(console script: ``nnmpc-pretrain``; the two commands above regenerate the packaged
checkpoints, about 2–3 min each on one thread). Steps:

1. Data: B parallel trajectories of the nominal plant (seeded), random initial angles within
   the joint limits and random initial speeds, sampled at T (the robot's ``sample_time``), under a
   mix of input patterns (``data.kinds``, :mod:`train.data`): docs/model.md#pretraining's random
   piecewise-constant inputs, and patterns that change every sample as the NMPC's plans do
   (per-sample random inputs, random walks, bang-bang, dithered levels), all within ±u_max per
   joint. ``data.excitation``: ``open_loop`` (the DC-motor arm: the patterns are the voltages, a
   guard keeps the angles inside the limits) or ``feedback`` (torque-driven arms, which fall under
   gravity and speed up without bound under open-loop torques: a data-collection PD with gravity
   feed-forward tracks random joint references, the patterns are added to its torque);
   ``auto`` picks by the actuator.
2. Fit all weights (hidden and output layer, :mod:`train.fit`) with Adam and L-BFGS on the
   one-step squared error of the output target (angle or increment), then with Adam on the
   one-step plus the N-step rollout error (N_P: the robot's horizon), with input scaling from the training data and
   a held-out validation split (whole trajectories, every kind).
3. Report one-step and N-step RMSE per joint (rad) on the validation trajectories, overall and
   per excitation kind (logged and saved as JSON), and write the checkpoint atomically
   (:mod:`nnmpc.predictors.checkpoint`).

The config's keys and their ranges: :mod:`train.config`.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any, cast

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnmpc.cli import conf_dir, exit_user_error, precheck, without_hydra
from nnmpc.errors import ConfigError, UserError, debug_requested, describe, find_user_error
from nnmpc.io import write_json_atomic
from nnmpc.predictors.checkpoint import robot_signature, save_checkpoint
from nnmpc.predictors.joint_mlp import Inputs, JointMLPPredictor, Target
from nnmpc.rundir import register_resolvers
from train.config import data_kwargs, fit_options, validate_pretrain_config
from train.data import Trajectories, auto_excitation, collect_trajectories, input_scaling, split_by_kind
from train.fit import evaluate, evaluate_by_kind, fit, format_table

log = logging.getLogger(__name__)


def auto_inputs(robot: Any) -> str:
    """``paper+prev_voltage`` for DC-motor arms (behind the gears the joints are nearly decoupled),
    ``all+prev`` for every other actuator (joints coupled through M⁻¹). Chosen by measurement:
    ``benchmarks/predictors.py --robots panda ur5`` compares the options on held-out data."""
    return "paper+prev_voltage" if robot.actuator.constants().get("type") == "dc_motor" else "all+prev"


def _collect(cfg: DictConfig, robot: Any) -> tuple[Trajectories, Trajectories, dict[str, Any]]:
    """(train, val, the collection's keyword arguments): the excitation data of the config."""
    dc = cfg.data
    kwargs = data_kwargs(dc, float(cfg.sample_time), int(cfg.plant.substeps))
    if kwargs["excitation"] == "auto":
        kwargs["excitation"] = auto_excitation(robot)
    t0 = time.perf_counter()
    n_total = int(dc.n_train) + int(dc.n_val)
    data = collect_trajectories(robot, n_total, int(dc.steps), int(cfg.seed), **kwargs)
    log.info("collected %d trajectories x %d samples (%s) in %.1f s (|theta| max %.2f rad)", n_total, int(dc.steps),
             kwargs["kinds"], time.perf_counter() - t0, float(data.theta.abs().max()))
    train, val = split_by_kind(data, kwargs["kinds"], int(dc.n_val), int(cfg.seed) + 1)
    return train, val, kwargs


def _model(cfg: DictConfig, robot: Any, train: Trajectories, excitation: str) -> JointMLPPredictor:
    """The untrained joint predictor of the config, its inputs scaled to the training data."""
    inputs_choice = str(cfg.model.get("inputs", "paper"))
    inputs = cast(Inputs, auto_inputs(robot) if inputs_choice == "auto" else inputs_choice)
    log.info("robot %s (%d joints, %s input): excitation %s, model inputs %s, T = %g s", robot.description.name,
             robot.n_joints, robot.input_name, excitation, inputs, float(cfg.sample_time))
    offset, scale = input_scaling(train, inputs)
    return JointMLPPredictor(n_joints=robot.n_joints, hidden=int(cfg.model.hidden),
                             target=cast(Target, str(cfg.model.target)), inputs=inputs, in_offset=offset,
                             in_scale=scale, generator=torch.Generator().manual_seed(int(cfg.seed) + 2),
                             dtype=getattr(torch, str(cfg.model.dtype)))


def pretrain(cfg: DictConfig, out_dir: str | Path | None = None) -> dict[str, Any]:
    """Collect data, fit, evaluate, write checkpoint and metrics. Returns a summary dict with
    ``model``, ``metrics`` (validation, all kinds), ``metrics_by_kind``, ``history``,
    ``checkpoint`` and ``metrics_path``."""
    validate_pretrain_config(cfg)
    robot = _build_robot(cfg)
    torch.set_num_threads(int(cfg.torch_threads))
    torch.manual_seed(int(cfg.seed))
    out = Path(out_dir) if out_dir is not None else Path.cwd()
    t0 = time.perf_counter()
    train, val, kwargs = _collect(cfg, robot)
    model = _model(cfg, robot, train, kwargs["excitation"])
    history = fit(model, train, val, fit_options(cfg.train), seed=int(cfg.seed) + 3)
    horizon = int(cfg.eval.horizon)
    by_kind = evaluate_by_kind(model, val, horizon)
    metrics = by_kind["all"]
    for name, met in by_kind.items():
        log.info("validation RMSE per joint (rad), %s:\n%s", name, format_table(met, horizon))
    ckpt_path = Path(cfg.output.checkpoint) if cfg.output.checkpoint else out / "joint_mlp.pt"
    all_metrics = {"validation": metrics, "validation_by_kind": by_kind, "train": evaluate(model, train, horizon),
                   "history": history, "seconds": time.perf_counter() - t0}
    save_checkpoint(ckpt_path, model, robot_signature(robot, float(cfg.sample_time)),
                    config=OmegaConf.to_container(cfg, resolve=True),  # type: ignore[arg-type]
                    metrics=all_metrics)
    metrics_path = out / "pretrain_metrics.json"
    write_json_atomic(metrics_path, {"checkpoint": str(ckpt_path), **all_metrics})
    log.info("checkpoint written to %s; metrics to %s (%.0f s)", ckpt_path, metrics_path, all_metrics["seconds"])
    if not math.isfinite(max(metrics[f"{horizon}_step_rmse"])):
        raise RuntimeError("pretraining diverged: non-finite validation error")
    return {"model": model, "metrics": metrics, "metrics_by_kind": by_kind, "history": history,
            "checkpoint": ckpt_path, "metrics_path": metrics_path}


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
