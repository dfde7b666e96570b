"""The pretraining config (``conf/pretrain.yaml``): its check before anything is built, and the
option objects it gives (:class:`~train.data.ExcitationOptions`, :class:`~train.fit.FitOptions`).

Each key's range is stated once: ``data.*`` by :class:`~train.data.ExcitationOptions` and
:class:`~train.data.Feedback`, ``train.*`` by :class:`~train.fit.FitOptions`, ``sample_time`` by
:class:`~nnmpc.runspec.RunSpec`, ``seed`` and ``torch_threads`` as for a run
(:mod:`nnmpc.validation.run_keys`), and the rest (the model block, the data's sizes, the
evaluation horizon, the plant's substeps) in :data:`PRETRAIN_KEYS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from nnmpc.errors import ConfigError
from nnmpc.params import Rule, bad, int_ge, is_int, one_of, problems
from nnmpc.runspec import RunSpec
from nnmpc.validation.keys import is_map, value
from nnmpc.validation.resources import MAX_SUBSTEPS
from nnmpc.validation.run_keys import SEED, key_problems, threads_rule
from nnmpc.validation.targets import number_problems
from train.data import ExcitationOptions, Feedback
from train.fit import FitOptions

MODEL_INPUTS = ("auto", "paper", "paper+prev_voltage", "all", "all+prev")
"""``model.inputs`` of the pretraining config: a :data:`~nnmpc.predictors.joint_mlp.INPUTS` option, or
``auto`` (:func:`train.pretrain.auto_inputs`)."""

PRETRAIN_KEYS = {
    "seed": SEED,
    "plant.substeps": Rule(lambda x: is_int(x) and 1 <= x <= MAX_SUBSTEPS, f"an integer in 1..{MAX_SUBSTEPS}"),
    "model.hidden": int_ge(1, "(tanh units per joint net)"),
    "model.target": one_of("increment", "angle"),
    "model.inputs": one_of(*MODEL_INPUTS),
    "model.dtype": one_of("float32", "float64"),
    "data.n_train": int_ge(1, "(trajectories)"),
    "data.n_val": int_ge(1, "(trajectories)"),
    "data.steps": int_ge(2, "(samples per trajectory)"),
    "eval.horizon": int_ge(1),
}


def _block(cfg: DictConfig, key: str, names: Any) -> dict[str, Any]:
    """The keys ``names`` of the block ``key`` that are set (plain values)."""
    node = value(cfg, key)
    if not is_map(node):
        return {}
    return {k: OmegaConf.to_container(node[k]) if is_map(node[k]) or OmegaConf.is_list(node[k]) else node[k]
            for k in node if k in names and node[k] is not None}


def pretrain_problems(cfg: DictConfig) -> list[str]:
    """One message per bad key of a pretraining config."""
    errors = problems(RunSpec, {"sample_time": value(cfg, "sample_time")})
    errors += key_problems(cfg, {**PRETRAIN_KEYS, "torch_threads": threads_rule()})
    data_names = set(ExcitationOptions.__dataclass_fields__) - {"feedback"}
    errors += problems(ExcitationOptions, _block(cfg, "data", data_names), "data.")
    errors += problems(Feedback, _block(cfg, "data.feedback", Feedback.__dataclass_fields__), "data.feedback.")
    errors += problems(FitOptions, _block(cfg, "train", FitOptions.__dataclass_fields__), "train.")
    steps = value(cfg, "data.steps")
    horizons = [(value(cfg, key), key) for key in ("eval.horizon", "train.multistep_horizon")]
    horizons = [(h, key) for h, key in horizons if is_int(h) and h >= 1]
    if is_int(steps) and horizons and steps < max(horizons)[0] + 2:
        h, key = max(horizons)
        errors.append(f"data.steps={steps!r} is invalid: allowed >= {key} + 2 = {h + 2} (windows of "
                      f"{h} steps need two earlier samples)")
    errors += number_problems(cfg, errors)
    out = value(cfg, "output.checkpoint")
    if out is not None and Path(str(out)).is_dir():
        errors.append(bad("output.checkpoint", out, "a file path (it is a directory), or null"))
    return errors


def validate_pretrain_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` listing every bad key of a pretraining config (one line each)."""
    errors = pretrain_problems(cfg)
    if errors:
        raise ConfigError("invalid pretraining config:\n  " + "\n  ".join(errors))


def feedback_settings(fc: Any) -> Feedback:
    """:class:`~train.data.Feedback` from the ``data.feedback`` block (None or missing keys: defaults)."""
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


def data_kwargs(dc: Any, sample_time: float, substeps: int) -> dict[str, Any]:
    """Keyword arguments of :func:`~train.data.collect_trajectories` from the ``data`` block:
    ``sample_time``, ``substeps`` and the :class:`~train.data.ExcitationOptions` fields."""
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


def fit_options(tc: Any, horizon: int | None = None) -> FitOptions:
    """:class:`~train.fit.FitOptions` from the ``train`` block."""
    return FitOptions(
        iterations=int(tc.iterations), lr=float(tc.lr), lr_final=float(tc.lr_final),
        batch_size=None if tc.batch_size is None else int(tc.batch_size),
        lbfgs_iterations=int(tc.lbfgs_iterations), multistep_iterations=int(tc.multistep_iterations),
        multistep_lr=float(tc.multistep_lr),
        multistep_horizon=int(tc.multistep_horizon) if horizon is None else horizon,
        multistep_weight=float(tc.multistep_weight), log_every=int(tc.log_every),
        multistep_lbfgs_iterations=int(tc.get("multistep_lbfgs_iterations", 0)))
