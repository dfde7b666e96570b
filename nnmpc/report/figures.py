"""The report's figures, one function per quantity, over one run or several overlaid.

Every function takes the runs (one: a single run's figure; several: one line per run, labelled by
what differs between them) and a :class:`Context` (the shared title), and returns a
``matplotlib.figure.Figure``, or a :class:`Skip` with the reason when there is nothing to show
(no moving objects, no mass change, a series the run did not record). :data:`FIGURES` lists them
in the order they are written.

Paper correspondences (Toshani & Farrokhi 2014): path3d and xyz Figs 6-8/15-17/22-24, tracking
error D_P Figs 9/18/25, link-obstacle distances Figs 10/19/26, inputs Figs 11/20, forecast error
Fig 20, link mass change Fig 28; adaptation: EᵀE and V* of eqs. [18], [26] and Theorem 1's bound
|ε| < λ|e| (eq. [25] with [49]).
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure

from nnmpc.report.data import RunData
from nnmpc.report.titles import CHARS_PER_INCH, title_line

DPI = 110
DESIRED_STYLE = {"color": "black", "ls": "--", "lw": 1.6, "zorder": 5}


@dataclass(frozen=True)
class Skip:
    """A figure with nothing to show, and why."""

    reason: str


@dataclass(frozen=True)
class Context:
    """title: the scenario(s); settings: the command line's ``key=value`` items the runs share
    (:func:`~nnmpc.report.titles.command_line`)."""

    title: str
    settings: Sequence[str] = ()


FigureResult = Figure | Skip


def _color(i: int) -> str:
    return f"C{i % 10}"


def _figure(nrows: int = 1, ncols: int = 1, height: float = 2.6, width: float = 8.0, sharex: bool = True):
    fig = Figure(figsize=(width, 0.9 + height * nrows), dpi=DPI)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def _finish(fig: Figure, ctx: Context, what: str, runs: list[RunData]) -> Figure:
    """Title: one line naming the quantity, the scenario and the command line's settings, long
    values shortened (:func:`~nnmpc.report.titles.title_line`; the caption file has them whole); a
    figure-level legend naming the runs when there are several."""
    chars = int(CHARS_PER_INCH * fig.get_figwidth())
    fig.suptitle(title_line(what, ctx.title, ctx.settings, chars), fontsize=9)
    if len(runs) > 1:
        handles = [fig.axes[0].plot([], [], color=_color(i), lw=2)[0] for i in range(len(runs))]
        labels = ["\n".join(textwrap.wrap(r.label, 60)) for r in runs]
        fig.legend(handles, labels, loc="lower center", ncol=min(len(runs), 3), fontsize=7, frameon=False)
        fig.tight_layout(rect=(0, 0.04 + 0.035 * ((len(runs) + 2) // 3), 1, 1))
    else:
        fig.tight_layout()
    return fig


def _log_y(ax, empty: str = "no finite values") -> None:
    """Log y-scale if the axes' lines hold a positive finite value; else a note, linear scale."""
    ys = [np.asarray(ln.get_ydata(), dtype=np.float64) for ln in ax.get_lines()]
    if any(((y > 0) & np.isfinite(y)).any() for y in ys):
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, empty, ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.4")


def _mark_times(ax, run: RunData) -> None:
    """Vertical markers: the end of the initial hold, a scheduled mass change."""
    sc = run.scenario
    if sc is None:
        return
    if getattr(sc, "hold_time", 0.0) > 0:
        ax.axvline(sc.hold_time, color="0.5", ls=":", lw=1)
    if sc.mass_event is not None:
        ax.axvline(sc.mass_event.time, color="crimson", ls="--", lw=1)


def _mark_contacts(ax, runs: list[RunData]) -> None:
    """Shade the samples where a plant that simulates contacts (MuJoCo) reported an arm–obstacle
    contact (the history's ``contact`` series)."""
    for r in runs:
        c = r.ts.get("contact")
        if c is not None and c.shape == r.t.shape and bool(np.any(c > 0)):
            ax.fill_between(r.t, 0, 1, where=c > 0, step="post", color="crimson", alpha=0.15, lw=0,
                            transform=ax.get_xaxis_transform())


def _obstacle_names(run: RunData, m: int) -> list[str]:
    """Names of the M obstacles of ``link_distances`` (spheres first, then boxes)."""
    if run.scenario is None:
        return [f"obstacle {j + 1}" for j in range(m)]
    names = [s.name for s in run.scenario.sphere_list] + [name for name, _ in run.scenario.box_list]
    return names if len(names) == m else [f"obstacle {j + 1}" for j in range(m)]


def _object_names(run: RunData, m: int) -> list[str]:
    """Names of the forecast objects (the moving spheres, then the target)."""
    if run.scenario is None:
        return [f"object {j + 1}" for j in range(m)]
    names = [s.name for s in run.scenario.sphere_list] + (["target"] if run.scenario.target_is_moving_object else [])
    return names if len(names) == m else [f"object {j + 1}" for j in range(m)]


def _d_safe(run: RunData) -> float | None:
    """The clearance penalty's safety distance (m) if the run's cost has one switched on."""
    cost = run.cfg.get("cost", {})
    if not isinstance(cost, dict) or cost.get("clearance") is False:
        return None
    from nnmpc.report.data import flatten

    for k, v in flatten(cost).items():
        if k.endswith("d_safe") and isinstance(v, (int, float)):
            return float(v)
    return None


# --- figures -------------------------------------------------------------------------------------
def path3d(runs: list[RunData], ctx: Context) -> FigureResult:
    """The EE path in 3D over the desired path (drawn on top), the boxes, each sphere at its
    closest approach (true radius) with its centre's path, the arm at that time, S3's target."""
    import mpl_toolkits.mplot3d  # noqa: F401 (registers the 3d projection)

    fig = Figure(figsize=(7.5, 6.5), dpi=DPI)
    ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False
    pts = []
    ref = runs[0]
    for i, r in enumerate(runs):
        ee = r.ts["ee"]
        ax.plot(*ee.T, color=_color(i) if len(runs) > 1 else "tab:blue", lw=1.4, zorder=2,
                label="end effector" if len(runs) == 1 else None)
        pts.append(ee)
    sc = ref.scenario
    target = sc is not None and sc.target_is_moving_object
    if np.ptp(ref.ts["desired"], axis=0).max() < 1e-9:  # a point reference (S0): a marker, not a line
        ax.scatter(*ref.ts["desired"][0], color="black", marker="X", s=80, zorder=6, label="desired point")
    else:
        ax.plot(*ref.ts["desired"].T, **DESIRED_STYLE, label="target path" if target else "desired path")
    pts.append(ref.ts["desired"])
    if sc is not None:
        for name, box in sc.box_list:
            c, h = np.asarray(box.center), np.asarray(box.half_extents)
            for e in _cube_edges(c, h):
                ax.plot(*e.T, color="firebrick", lw=1, zorder=1)
            ax.text(*(c + h * [0, 0, 1.3]), name, color="firebrick", fontsize=8)
            pts += [c - h, c + h]
        dist = ref.ts.get("link_distances")
        for j, s in enumerate(sc.sphere_list):
            centres = np.stack([sc.sphere_positions(float(t))[j] for t in ref.t])
            ok = np.isfinite(centres).all(axis=1)
            if not ok.any():
                continue
            ax.plot(*centres[ok].T, color="darkorange", lw=1, zorder=1)
            if dist is not None and dist.ndim == 3 and dist.shape[2] > j:
                k = int(np.nanargmin(np.where(ok, dist[:, :, j].min(axis=1), np.inf)))
            else:
                k = int(np.nanargmin(np.where(ok, np.linalg.norm(ref.ts["ee"] - centres, axis=1), np.inf)))
            _wire_sphere(ax, centres[k], s.radius, color="darkorange")
            ax.text(*(centres[k] + [0, 0, 1.2 * s.radius]), f"{s.name} r={s.radius:g} m, t={ref.t[k]:.1f} s",
                    color="darkorange", fontsize=8)
            pts += [centres[ok], centres[k] - s.radius, centres[k] + s.radius]
        clearance = ref.ts.get("clearance", np.full(len(ref.t), np.inf))
        finite = bool(np.isfinite(clearance).any())
        k_arm = int(np.nanargmin(np.where(np.isfinite(clearance), clearance, np.nan))) if finite else len(ref.t) - 1
        pts.append(_draw_arm(ax, ref, k_arm, "closest to an obstacle" if finite else "at the end"))
        if target:
            cap = ref.metrics.get("capture_time_s")
            if isinstance(cap, (int, float)) and np.isfinite(cap):
                k = int(np.argmin(np.abs(ref.t - cap)))
                p = ref.ts["desired"][k]
                _wire_sphere(ax, p, sc.capture_radius, color="green")
                ax.scatter(*p, color="green", marker="*", s=120, zorder=6,
                           label=f"caught at t={cap:.1f} s (within {100 * sc.capture_radius:g} cm)")
            else:
                ax.scatter(*ref.ts["desired"][-1], color="green", marker="x", s=60, zorder=6,
                           label="target, not caught")
    _equal_axes(ax, np.concatenate([np.asarray(p).reshape(-1, 3) for p in pts]))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)
    return _finish(fig, ctx, "end-effector path", runs)


def _cube_edges(center: np.ndarray, half: np.ndarray) -> list[np.ndarray]:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + center
    return [corners[[i, j]] for i in range(8) for j in range(i + 1, 8)
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1]


def _wire_sphere(ax, centre: np.ndarray, radius: float, color: str) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    ax.plot_wireframe(centre[0] + radius * np.cos(u) * np.sin(v), centre[1] + radius * np.sin(u) * np.sin(v),
                      centre[2] + radius * np.cos(v), color=color, lw=0.5, alpha=0.6, zorder=1)


def _draw_arm(ax, run: RunData, k: int, why: str) -> np.ndarray:
    """The arm's capsule axes at sample k (grey, labelled with the time and ``why``), when the
    run's robot can be built; returns the points drawn (P, 3) m."""
    if run.robot is None:
        return np.zeros((0, 3))
    import torch

    with torch.no_grad():
        seg = run.robot.kinematics.capsule_segments(torch.as_tensor(run.ts["theta"][k])[None])[0].numpy()
    for a, b in seg:
        ax.plot(*np.stack([a, b]).T, color="0.45", lw=3, alpha=0.7, zorder=1)
    ax.scatter(*seg[:, 0].T, color="0.3", s=8, zorder=1)
    ax.text(*seg[0, 0], f"arm at t={run.t[k]:.1f} s ({why})", color="0.3", fontsize=7)
    return seg.reshape(-1, 3)


def _equal_axes(ax, pts: np.ndarray) -> None:
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = 0.5 * (lo + hi), 0.5 * max(float((hi - lo).max()), 0.1) * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))


def xyz(runs: list[RunData], ctx: Context) -> FigureResult:
    """x, y, z of the EE against the desired path (dashed, on top)."""
    fig, axes = _figure(3, 1, height=1.8)
    for i, name in enumerate("xyz"):
        ax = axes[i, 0]
        for j, r in enumerate(runs):
            ax.plot(r.t, r.ts["ee"][:, i], color=_color(j) if len(runs) > 1 else "tab:blue", lw=1.2,
                    label="end effector" if len(runs) == 1 else None)
        target = runs[0].scenario is not None and runs[0].scenario.target_is_moving_object
        ax.plot(runs[0].t, runs[0].ts["desired"][:, i], **DESIRED_STYLE, label="target" if target else "desired")
        _mark_times(ax, runs[0])
        ax.set_ylabel(f"{name} (m)")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, ctx, "end-effector coordinates", runs)


def _u_max(run: RunData) -> np.ndarray | None:
    if run.robot is not None:
        bound = getattr(run.robot, "u_max", None)
        if bound is None:
            bound = getattr(run.robot, "v_max", None)
        if bound is not None:
            return np.broadcast_to(np.asarray(bound, dtype=np.float64), (run.labels.n_joints,))
    return None


def _input_key(run: RunData) -> str | None:
    return next((k for k in ("u", "voltage") if k in run.ts), None)


def inputs(runs: list[RunData], ctx: Context) -> FigureResult:
    """The actuator inputs u (V1…Vn or τ1…τn) with their bounds."""
    key = _input_key(runs[0])
    if key is None:
        return Skip("the run recorded no actuator inputs")
    labels = runs[0].labels
    unit = f" ({labels.input_unit})" if labels.input_unit else ""
    bound = _u_max(runs[0])
    if len(runs) == 1:
        fig, axes = _figure(1, 1, height=3.2)
        ax = axes[0, 0]
        for j, name in enumerate(labels.inputs):
            ax.plot(runs[0].t, runs[0].ts[key][:, j], color=_color(j), lw=1, label=name)
        if bound is not None:
            for b in sorted(set(bound.tolist())):
                ax.axhline(b, color="0.5", ls=":", lw=1)
                ax.axhline(-b, color="0.5", ls=":", lw=1)
        _mark_times(ax, runs[0])
        ax.set_ylabel(f"{labels.input_symbol}{unit}")
        ax.legend(fontsize=7, ncol=min(labels.n_joints, 7), loc="upper right")
        axes[-1, 0].set_xlabel("t (s)")
    else:
        fig, axes = _figure(labels.n_joints, 1, height=1.5)
        for j, name in enumerate(labels.inputs):
            for i, r in enumerate(runs):
                rk = _input_key(r)
                if rk is not None:
                    axes[j, 0].plot(r.t, r.ts[rk][:, j], color=_color(i), lw=1)
            axes[j, 0].set_ylabel(f"{name}{unit}")
            _mark_times(axes[j, 0], runs[0])
        axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, ctx, labels.input_title, runs)


def joints(runs: list[RunData], ctx: Context) -> FigureResult:
    """Joint angles θ and velocities dθ/dt."""
    labels = runs[0].labels
    if len(runs) == 1:
        fig, axes = _figure(2, 1, height=2.4)
        r = runs[0]
        for j in range(labels.n_joints):
            axes[0, 0].plot(r.t, r.ts["theta"][:, j], color=_color(j), lw=1, label=labels.angles[j])
            axes[1, 0].plot(r.t, r.ts["theta_dot"][:, j], color=_color(j), lw=1, label=labels.velocities[j])
        axes[0, 0].set_ylabel("θ (rad)")
        axes[1, 0].set_ylabel("dθ/dt (rad/s)")
        for ax in axes[:, 0]:
            _mark_times(ax, r)
            ax.legend(fontsize=7, ncol=min(labels.n_joints, 7), loc="upper right")
        axes[-1, 0].set_xlabel("t (s)")
    else:
        fig, axes = _figure(labels.n_joints, 2, height=1.5, width=10)
        for j in range(labels.n_joints):
            for i, r in enumerate(runs):
                axes[j, 0].plot(r.t, r.ts["theta"][:, j], color=_color(i), lw=1)
                axes[j, 1].plot(r.t, r.ts["theta_dot"][:, j], color=_color(i), lw=1)
            axes[j, 0].set_ylabel(f"{labels.angles[j]} (rad)")
            axes[j, 1].set_ylabel(f"{labels.velocities[j]} (rad/s)")
        for ax in axes[-1]:
            ax.set_xlabel("t (s)")
    return _finish(fig, ctx, "joint angles and velocities", runs)


def tracking_error(runs: list[RunData], ctx: Context) -> FigureResult:
    """D_P(t) = |p − p_d| in cm, log scale; RMSE after the hold in the legend."""
    fig, axes = _figure(1, 1, height=3.0)
    ax = axes[0, 0]
    for i, r in enumerate(runs):
        rmse = r.metrics.get("tracking_rmse_m")
        note = f" (RMSE {100 * rmse:.2f} cm)" if isinstance(rmse, (int, float)) else ""
        ax.plot(r.t, 100 * np.maximum(r.ts["tracking_error"], 1e-6), color=_color(i), lw=1.2,
                label=("D_P" if len(runs) == 1 else r.label[:40]) + note)
    _mark_times(ax, runs[0])
    sc = runs[0].scenario
    if sc is not None and sc.target_is_moving_object:
        ax.axhline(100 * sc.capture_radius, color="green", ls=":", lw=1, label="capture radius")
    _log_y(ax)
    ax.set_ylabel("D_P (cm)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7, loc="upper right")
    return _finish(fig, ctx, "tracking error D_P", runs)


def link_distances(runs: list[RunData], ctx: Context) -> FigureResult:
    """Surface distance between each link and each obstacle (cm), from the plant's true state;
    0 is contact, the dotted line the clearance penalty's d_safe; shaded: samples with a simulated
    contact (MuJoCo plant)."""
    have = [r for r in runs if "link_distances" in r.ts]
    if not have:
        return Skip("the run's history has no link_distances (recorded by newer runs)")
    d0 = have[0].ts["link_distances"]
    if d0.ndim != 3 or d0.shape[2] == 0:
        return Skip("no obstacles in this run")
    labels = have[0].labels
    names = _obstacle_names(have[0], d0.shape[2])
    per_link = [_per_link(r) for r in have]
    n_links = per_link[0].shape[1]
    fig, axes = _figure(n_links, 1, height=1.45)
    styles = ["-", "--", ":", "-."]
    d_safe = _d_safe(have[0])
    for j in range(n_links):
        ax = axes[j, 0]
        for i, (r, d) in enumerate(zip(have, per_link, strict=True)):
            for m, name in enumerate(names):
                color, ls = (_color(m), "-") if len(have) == 1 else (_color(i), styles[m % len(styles)])
                ax.plot(r.t, 100 * d[:, j, m], color=color, ls=ls, lw=1,
                        label=name if (i == 0 and (len(have) == 1 or j == 0)) else None)
        ax.axhline(0.0, color="crimson", lw=0.8)
        if d_safe is not None:
            ax.axhline(100 * d_safe, color="0.4", ls=":", lw=1)
        ax.set_ylabel(f"{labels.links[j] if j < len(labels.links) else f'link {j + 1}'} (cm)", fontsize=8)
        _mark_times(ax, have[0])
        _mark_contacts(ax, have)
    axes[0, 0].legend(fontsize=7, ncol=len(names), loc="upper right",
                      title=None if len(have) == 1 else "line style: obstacle", title_fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    what = "link–obstacle distances" + (f" (d_safe = {100 * d_safe:g} cm dotted)" if d_safe is not None else "")
    return _finish(fig, ctx, what, have)


def _per_link(run: RunData) -> np.ndarray:
    """(N, C, M) capsule distances → (N, n_links, M), the minimum over each link's capsules."""
    d = run.ts["link_distances"]
    c = d.shape[1]
    links = None
    if run.robot is not None:
        cl = getattr(run.robot.kinematics, "capsule_links", None)
        if cl is not None and len(cl) == c:
            links = np.asarray(cl.cpu().numpy() if hasattr(cl, "cpu") else cl, dtype=int)
    if links is None:
        return d
    n = int(links.max()) + 1
    return np.stack([d[:, links == j].min(axis=1) for j in range(n)], axis=1)


def forecast_error(runs: list[RunData], ctx: Context) -> FigureResult:
    """Each forecast object's largest error over the horizon per sample (paper Fig 20), cm."""
    have = [r for r in runs if r.has("object_forecast_error")]
    if not have:
        return Skip("no moving objects in this run: nothing is forecast")
    fig, axes = _figure(1, 1, height=3.0)
    ax = axes[0, 0]
    styles = ["-", "--", ":", "-."]
    for i, r in enumerate(have):
        err = r.ts["object_forecast_error"]
        for m, name in enumerate(_object_names(r, err.shape[1])):
            color, ls = (_color(m), "-") if len(have) == 1 else (_color(i), styles[m % len(styles)])
            ax.plot(r.t, 100 * err[:, m], color=color, ls=ls, lw=1.1, label=name if i == 0 else None)
    _log_y(ax)
    ax.set_ylabel("max error over horizon (cm)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7, loc="upper right", title=None if len(have) == 1 else "line style: object",
              title_fontsize=7)
    return _finish(fig, ctx, "object forecast error", have)


def joint_prediction(runs: list[RunData], ctx: Context) -> FigureResult:
    """The joint predictor's one-step error |θ(k+1) − θ̂(k+1)| and N_P-step error (rad, log)."""
    have = [r for r in runs if "theta_pred_next" in r.ts and len(r.t) > 1]
    if not have:
        return Skip("the run recorded no joint predictions")
    fig, axes = _figure(2, 1, height=2.2)
    labels = have[0].labels
    n_p = have[0].ts["predicted_theta"].shape[1] if "predicted_theta" in have[0].ts else "N_P"
    for i, r in enumerate(have):
        one = np.abs(r.ts["theta"][1:] - r.ts["theta_pred_next"][:-1])
        hor = np.abs(r.ts["horizon_error"]) if "horizon_error" in r.ts else None
        if len(have) == 1:
            for j in range(labels.n_joints):
                axes[0, 0].plot(r.t[1:], np.maximum(one[:, j], 1e-9), color=_color(j), lw=0.9, label=labels.angles[j])
                if hor is not None:
                    axes[1, 0].plot(r.t, hor[:, j], color=_color(j), lw=0.9, label=labels.angles[j])
        else:
            axes[0, 0].plot(r.t[1:], np.sqrt(np.mean(one**2, axis=1)), color=_color(i), lw=0.9)
            if hor is not None:
                axes[1, 0].plot(r.t, np.sqrt(np.mean(hor**2, axis=1)), color=_color(i), lw=0.9)
    for ax, what in zip(axes[:, 0], ("one-step", f"{n_p}-step"), strict=True):
        _log_y(ax, f"no {what} errors yet (the run is shorter than the horizon)")
        ax.set_ylabel(f"{what} |error| (rad)" if len(have) == 1 else f"{what} RMS over joints (rad)", fontsize=8)
        _mark_times(ax, have[0])
    if len(have) == 1:
        axes[0, 0].legend(fontsize=7, ncol=min(labels.n_joints, 7), loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, ctx, "joint-prediction errors", have)


def adaptation(runs: list[RunData], ctx: Context) -> FigureResult:
    """EᵀE (log), V* = cost + EᵀE, and Theorem 1's bound: the a-posteriori error |ε| of each
    Lyapunov update against λ|e| (single run: per joint; several: max_i |ε_i| / (λ|e_i|) ≤ 1)."""
    have = [r for r in runs if r.has("ete") or r.has("v_star")]
    if not have:
        return Skip("the run recorded no adaptation quantities")
    bound_runs = [r for r in have if r.has("a_posteriori_error") and r.has("error_bound")]
    rows = 3 if bound_runs else 2
    fig, axes = _figure(rows, 1, height=2.0)
    labels = have[0].labels
    for i, r in enumerate(have):
        c = _color(i) if len(have) > 1 else "tab:blue"
        if r.has("ete"):
            axes[0, 0].plot(r.t, np.where(r.ts["ete"] > 0, r.ts["ete"], np.nan), color=c, lw=1)
        if r.has("v_star"):
            axes[1, 0].plot(r.t, r.ts["v_star"], color=c if len(have) > 1 else "tab:purple", lw=1)
    _log_y(axes[0, 0])
    axes[0, 0].set_ylabel("EᵀE (rad²)")
    axes[1, 0].set_ylabel("V* = J* + EᵀE")
    what = "adaptation"
    if bound_runs:
        ax = axes[2, 0]
        shares = []
        for r in bound_runs:
            eps, bound = r.ts["a_posteriori_error"], r.ts["error_bound"]
            ok = np.isfinite(eps) & np.isfinite(bound) & (bound > 0)
            shares.append(float(np.mean(eps[ok] <= bound[ok] * (1 + 1e-9))) if ok.any() else float("nan"))
            if len(have) == 1:
                for j in range(labels.n_joints):
                    ax.plot(r.t, np.where(ok[:, j], eps[:, j], np.nan), color=_color(j), lw=1, label=f"|ε{j + 1}|")
                    ax.plot(r.t, np.where(ok[:, j], bound[:, j], np.nan), color=_color(j), lw=0.8, ls="--",
                            alpha=0.7, label=f"λ|e{j + 1}|")
                ax.set_ylabel("|ε|, λ|e| (rad)")
                ax.legend(fontsize=6, ncol=2 * min(labels.n_joints, 5), loc="lower right")
            else:
                ratio = np.where(ok, eps / np.where(ok, bound, 1.0), np.nan)
                ax.plot(r.t, np.nanmax(np.where(ok, ratio, -np.inf), axis=1), color=_color(have.index(r)), lw=1)
                ax.axhline(1.0, color="crimson", lw=0.8)
                ax.set_ylabel("max_i |ε_i| / λ|e_i|")
        _log_y(ax)
        what += " — |ε| ≤ λ|e| (Theorem 1) at " + ", ".join(f"{100 * s:.1f} %" for s in shares) + " of updates"
    for ax in axes[:, 0]:
        _mark_times(ax, have[0])
    axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, ctx, what, have)


def link_mass(runs: list[RunData], ctx: Context) -> FigureResult:
    """The plant's true link masses with the change marked (paper Fig 28), and D_P around it."""
    have = [r for r in runs if "link_mass" in r.ts and np.ptp(r.ts["link_mass"], axis=0).max() > 0]
    if not have:
        return Skip("link masses constant: no mass change in this run")
    fig, axes = _figure(2, 1, height=2.2)
    labels = have[0].labels
    r0 = have[0]
    changed = np.flatnonzero(np.ptp(r0.ts["link_mass"], axis=0) > 0)
    for j in range(labels.n_joints):
        axes[0, 0].plot(r0.t, r0.ts["link_mass"][:, j], color=_color(j), lw=1.5 if j in changed else 0.8,
                        label=f"{labels.links[j]}")
    k = int(np.flatnonzero(np.any(np.diff(r0.ts["link_mass"], axis=0) != 0, axis=1))[0]) + 1
    t_change = float(r0.t[k])
    for c in changed:
        before, after = r0.ts["link_mass"][k - 1, c], r0.ts["link_mass"][k, c]
        axes[0, 0].annotate(f"{labels.links[c]}: {before:g} → {after:g} kg at t={t_change:g} s",
                            (t_change, after), xytext=(8, -14), textcoords="offset points", fontsize=8,
                            color="crimson")
    axes[0, 0].set_ylabel("mass (kg)")
    axes[0, 0].legend(fontsize=7, ncol=min(labels.n_joints, 7), loc="center right")
    for i, r in enumerate(have):
        axes[1, 0].plot(r.t, 100 * np.maximum(r.ts["tracking_error"], 1e-6), color=_color(i) if len(have) > 1
                        else "tab:blue", lw=1)
    _log_y(axes[1, 0])
    axes[1, 0].set_ylabel("D_P (cm)")
    for ax in axes[:, 0]:
        ax.axvline(t_change, color="crimson", ls="--", lw=1)
    axes[-1, 0].set_xlabel("t (s)")
    return _finish(fig, ctx, "link mass change", have)


def solve_time(runs: list[RunData], ctx: Context) -> FigureResult:
    """NMPC solve time per sample (ms); median in the legend."""
    fig, axes = _figure(1, 1, height=2.6)
    ax = axes[0, 0]
    for i, r in enumerate(runs):
        ms = 1e3 * r.ts["solve_time"]
        ax.plot(r.t, ms, color=_color(i), lw=0.9, label=f"median {np.nanmedian(ms):.1f} ms")
    ax.set_ylabel("solve time (ms)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7, loc="upper right")
    return _finish(fig, ctx, "NMPC solve time (wall clock)", runs)


#: name → figure function, in the order written.
FIGURES: dict[str, Callable[[list[RunData], Context], FigureResult]] = {
    "path3d": path3d,
    "xyz": xyz,
    "tracking_error": tracking_error,
    "link_distances": link_distances,
    "inputs": inputs,
    "joints": joints,
    "joint_prediction": joint_prediction,
    "forecast_error": forecast_error,
    "adaptation": adaptation,
    "link_mass": link_mass,
    "solve_time": solve_time,
}
