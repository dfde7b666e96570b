"""What a closed-loop run reports (docs/model.md#metrics), computed per robot from its time series, and a
campaign's aggregate over its robots (docs/model.md#campaigns)."""

from __future__ import annotations

import functools
import math
from collections import deque
from typing import Any

import numpy as np
import torch

from nnmpc.predictors.base import JointPredictionModel, offset_kwargs
from nnmpc.scenarios import Scenario

__all__ = ["AGGREGATED", "HIGHER_IS_BETTER", "MAX_FAILED_SHARE", "MAX_HELD_SHARE", "aggregate", "campaign_counts",
           "capture_time", "health", "horizon_error", "robot_metrics", "summary_stats"]

#: the per-robot metrics a campaign aggregates (those its robots have), in display order
AGGREGATED = ("tracking_rmse_m", "tracking_max_m", "tracking_rmse_after_change_m", "min_clearance_m", "collisions",
              "capture_time_s", "solver_fallbacks", "measurement_holds", "adaptation_skipped_rows",
              "input_saturation_share", "joint_velocity_violations", "joint_limit_violations",
              "joint_limit_hits", "samples_at_joint_limit", "solver_iterations_mean", "ete_final", "v_star_median",
              "contact_samples", "peak_contact_force_n", "self_contact_samples")
#: metrics where larger is better (their worst robot has the smallest value)
HIGHER_IS_BETTER = ("min_clearance_m",)
#: a robot whose solver failed (fell back to the shifted previous plan) at more than this share
#: of its samples was not controlled
MAX_FAILED_SHARE = 0.5
#: ... likewise one whose measurement was held (missing or rejected) at more than this share
MAX_HELD_SHARE = 0.5


def health(a: dict[str, np.ndarray]) -> dict[str, Any]:
    """The health verdict of one robot's run from its time series ``a`` (K, ...): the share of
    samples at which the solver failed (``fallback``), the measurement was held (``held``) and
    a state or input was not finite (``theta``, ``theta_dot``, ``u``); ``controlled`` is False,
    with the ``reason``, when the solver failed at more than :data:`MAX_FAILED_SHARE` of the
    samples, the measurement was held at more than :data:`MAX_HELD_SHARE`, or any state or
    input was not finite. ``nnmpc-run`` exits with status 3 for a run that was not controlled;
    ``complete`` says only whether every sample ran."""
    k = len(a["t"])
    if k == 0:
        return {"solver_failure_share": None, "held_share": None, "nonfinite_share": None, "controlled": None,
                "reason": "no samples"}

    def per_sample(x: Any) -> np.ndarray:
        return np.asarray(x, dtype=np.float64).reshape(k, -1)

    failed = (per_sample(a["fallback"]) > 0).any(1)
    held = (per_sample(a["held"]) > 0).any(1)
    bad = np.zeros(k, dtype=bool)
    for key in ("theta", "theta_dot", "u"):
        if key in a:
            bad |= ~np.isfinite(per_sample(a[key])).all(1)
    shares = {name: float(np.mean(x)) for name, x in (("solver_failure_share", failed), ("held_share", held),
                                                        ("nonfinite_share", bad))}
    reasons = []
    if shares["solver_failure_share"] > MAX_FAILED_SHARE:
        reasons.append(f"the solver failed (fell back to the previous plan) at {int(failed.sum())} of {k} samples")
    if shares["held_share"] > MAX_HELD_SHARE:
        reasons.append(f"the measurement was missing or rejected (held) at {int(held.sum())} of {k} samples")
    if bad.any():
        reasons.append(f"states or inputs were not finite at {int(bad.sum())} of {k} samples")
    return {**shares, "controlled": not reasons, "reason": "; ".join(reasons) or None}


def capture_time(t: np.ndarray, dp: np.ndarray, radius: float, hold: float, sample_time: float) -> float:
    """Start of the first window of ``hold`` s with D_P < radius at every sample; NaN if none."""
    need = int(round(hold / sample_time)) + 1
    run = 0
    for i, ok in enumerate(dp < radius):
        run = run + 1 if ok else 0
        if run >= need:
            return float(t[i - need + 1])
    return math.nan


def horizon_error(model: JointPredictionModel, measured: deque[torch.Tensor], applied: deque[torch.Tensor],
                  n_p: int, output_offset: torch.Tensor | None = None,
                  input_offset: torch.Tensor | None = None) -> np.ndarray:
    """|θ(k) − θ̂(k)| (B, n), θ̂(k) the model's N_P-step prediction from θ(k−N_P), θ(k−N_P−1)
    under the inputs actually applied, with the disturbance offsets (B, n) in force now
    (adaptable models; NaN for others or too early). ``measured``, ``applied``: the last
    N_P + 2 samples' θ and u (B, n), newest last."""
    b, n = measured[-1].shape
    if not model.adaptable_parameters() or len(measured) < n_p + 2:
        return np.full((b, n), np.nan)
    m, a = list(measured), list(applied)
    k = len(m) - 1
    u_prev = a[k - n_p - 1] if model.uses_previous_input else None
    with torch.no_grad():
        pred = model.rollout(m[k - n_p], m[k - n_p - 1], torch.stack(a[k - n_p:k], 1), u_prev=u_prev,
                             **offset_kwargs(output_offset, input_offset))
    return (measured[k] - pred[:, -1]).abs().cpu().numpy()


class HorizonError:
    """The N_P-step prediction error of :func:`horizon_error`, sample by sample: call it with each
    sample's measured θ(k) (B, n) and applied u(k) (B, n); it keeps the last N_P + 2 of them (on
    ``device``, where the model is)."""

    def __init__(self, model: JointPredictionModel, horizon: int, device: torch.device):
        self.model, self.horizon, self.device = model, int(horizon), device
        self.measured: deque[torch.Tensor] = deque(maxlen=self.horizon + 2)
        self.applied: deque[torch.Tensor] = deque(maxlen=self.horizon + 2)

    def __call__(self, theta: torch.Tensor, u: torch.Tensor, output_offset: torch.Tensor | None = None,
                 input_offset: torch.Tensor | None = None) -> np.ndarray:
        """|θ(k) − θ̂(k)| (B, n) rad after adding sample k (NaN too early), with the controller's
        disturbance offsets (B, n) of sample k."""
        self.measured.append(theta.to(self.device))
        self.applied.append(u)
        return horizon_error(self.model, self.measured, self.applied, self.horizon, output_offset, input_offset)


def _nanstat(x: np.ndarray, fn) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else math.nan


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def robot_metrics(a: dict[str, np.ndarray], scenario: Scenario, final_theta: np.ndarray, u_max: np.ndarray,
                  lower: np.ndarray, upper: np.ndarray, velocity_limits: np.ndarray, clip_count: int,
                  sample_time: float, joint_limit_hits: int = 0) -> dict[str, Any]:
    """The metrics of docs/model.md#metrics of one robot from its time series ``a`` (T, ...) (the
    keys the closed loop records), its scenario and its final measured state. ``joint_limit_hits``:
    the plant's count of periods × joints on a joint stop (``Plant.stop_count``)."""
    t = a["t"]
    after = t >= scenario.hold_time
    dp = a["tracking_error"]
    u = a["u"]
    theta = a["theta"]
    one_step = np.vstack([theta[1:], final_theta[None]]) - a["theta_pred_next"]
    n_p = a["predicted_theta"].shape[1]
    np_err = a["horizon_error"]
    clear = np.concatenate([a["clearance"], a["clearance_period"]])
    m: dict[str, Any] = {
        "scenario": scenario.name,
        "samples": int(len(t)),
        "tracking_rmse_m": _nanstat(dp[after], _rmse),
        "tracking_max_m": _nanstat(dp[after], np.max),
        "min_clearance_m": float(np.min(clear)) if clear.size else math.inf,
        "collisions": int(np.sum(a["clearance_period"] < 0)),
        "input_saturation_share": float(np.mean(np.abs(u) >= 0.99 * u_max)) if u.size else math.nan,
        "plant_clip_count": int(clip_count),
        "joint_velocity_violations": int(np.sum(np.abs(a["theta_dot"]) > velocity_limits)),
        "joint_limit_violations": int(np.sum((theta > upper) | (theta < lower))),
        "joint_limit_hits": int(joint_limit_hits),
        "samples_at_joint_limit": int(np.sum(((theta >= upper) | (theta <= lower)).any(-1))) if theta.size else 0,
        "solve_time_ms": {"median": 1e3 * _nanstat(a["solve_time"], np.median),
                          "p95": 1e3 * _nanstat(a["solve_time"], lambda x: np.percentile(x, 95)),
                          "max": 1e3 * _nanstat(a["solve_time"], np.max)},
        "solver_iterations_mean": _nanstat(a["iterations"], np.mean),
        "solver_fallbacks": int(a["fallback"].sum()),
        "measurement_holds": int(a["held"].sum()),
        "adaptation_skipped_rows": int(a["adapt_skipped"].sum()),
        "joint_prediction_rmse_rad": {"one_step": np.sqrt(np.nanmean(one_step**2, axis=0)).tolist()
                                      if np.isfinite(one_step).any() else None,
                                      f"{n_p}_step": np.sqrt(np.nanmean(np_err**2, axis=0)).tolist()
                                      if np.isfinite(np_err).any() else None},
        "ete_final": float(a["ete"][-1]) if len(t) else math.nan,
        "v_star_median": _nanstat(a["v_star"], np.median),
        "health": health(a),
    }
    if "object_forecast_error" in a:
        err = a["object_forecast_error"]
        m["object_forecast_max_error_m"] = {"median": _nanstat(err, np.median), "max": _nanstat(err, np.max)}
        m["object_fit_time_ms_median"] = 1e3 * _nanstat(a["forecast_time"], np.median)
    if scenario.target_is_moving_object:
        m["capture_time_s"] = capture_time(t, dp, scenario.capture_radius, scenario.capture_hold, sample_time)
    if scenario.mass_event is not None:
        w = (t >= scenario.mass_event.time) & (t < scenario.mass_event.time + 40.0)
        m["tracking_rmse_after_change_m"] = _nanstat(dp[w], _rmse)
    if "contact" in a:  # a plant that simulates contacts (MuJoCo): what touched, besides the capsule clearance
        m["contact_samples"] = int(np.sum(a["contact"] > 0))
        m["peak_contact_force_n"] = float(np.max(a["contact_force"])) if len(t) else 0.0
        m["self_contact_samples"] = int(np.sum(a["self_contact"] > 0))
    return m


@functools.lru_cache(maxsize=64)
def _t975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy import stats

    return float(stats.t.ppf(0.975, dof))


def _finite_values(values: list[Any]) -> np.ndarray:
    out = [float(v) for v in values
           if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))]
    return np.asarray(out, dtype=np.float64)


def summary_stats(values: list[Any], higher_is_better: bool = False) -> dict[str, Any]:
    """Mean, standard deviation, median, 5th and 95th percentiles, worst value and the 95 %
    confidence interval of the mean (Student's t, n − 1 degrees of freedom) of the finite
    ``values``; ``n`` counts them, ``undefined`` the others (None, NaN: e.g. a capture time of a
    robot that never caught its target). NaN where there are too few values (the interval needs 2)."""
    x = _finite_values(values)
    n = int(x.size)
    out: dict[str, Any] = {"n": n, "undefined": len(values) - n}
    if n == 0:
        return {**out, **{k: math.nan for k in ("mean", "std", "median", "p05", "p95", "worst")},
                "ci95": [math.nan, math.nan]}
    mean = float(np.mean(x))
    std = float(np.std(x, ddof=1)) if n > 1 else math.nan
    half = float(_t975(n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    out.update(mean=mean, std=std, median=float(np.median(x)), p05=float(np.percentile(x, 5)),
               p95=float(np.percentile(x, 95)), worst=float(np.min(x) if higher_is_better else np.max(x)),
               ci95=[mean - half, mean + half])
    return out


def campaign_counts(robots: list[dict[str, Any]]) -> dict[str, int]:
    """How many robots ``collided`` (a true clearance < 0 at some RK4 node), ``fell_back`` (the
    solver applied a shifted previous plan at least once) and, when the scenario has a target,
    were ``not_caught``. (Each robot's :func:`health` verdict is in its metrics.)"""
    counts = {"robots": len(robots),
              "collided": sum(1 for m in robots if (m.get("collisions") or 0) > 0),
              "fell_back": sum(1 for m in robots if (m.get("solver_fallbacks") or 0) > 0)}
    if any("capture_time_s" in m for m in robots):
        counts["not_caught"] = sum(1 for m in robots if "capture_time_s" in m and not _finite_values(
            [m["capture_time_s"]]).size)
    return counts


def aggregate(robots: list[dict[str, Any]]) -> dict[str, Any]:
    """The campaign aggregate of per-robot metrics (:func:`robot_metrics` each, or read back from
    ``metrics.json``): :func:`summary_stats` of each :data:`AGGREGATED` metric the robots have."""
    out: dict[str, Any] = {}
    for key in AGGREGATED:
        if any(key in m for m in robots):
            out[key] = summary_stats([m.get(key) for m in robots], key in HIGHER_IS_BETTER)
    return out
