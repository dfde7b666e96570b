"""``nnmpc-report RUN_DIR``: paper-style figures from a finished run.

Reads ``timeseries.npz`` and ``config.yaml`` from the run directory and writes PNGs into
``RUN_DIR/figures/``: the 3D path with the obstacles, x/y/z against the desired path, voltages,
joint positions and velocities, the obstacle forecast error per sample (paper Fig 20) and the
solve time per sample.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

FIGURES = ("path3d", "xyz", "voltages", "joints", "forecast_error", "solve_time")


def _cube_edges(center: np.ndarray, half: np.ndarray) -> list[np.ndarray]:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + center
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                edges.append(corners[[i, j]])
    return edges


def write_report(run_dir: str | Path) -> list[Path]:
    """Write the figures of a run; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    run_dir = Path(run_dir)
    ts_path = run_dir / "timeseries.npz"
    if not ts_path.is_file():
        raise FileNotFoundError(f"{ts_path} not found: is {run_dir} a finished closed-loop run directory?")
    a = dict(np.load(ts_path))
    scenario = None
    cfg_path = run_dir / "config.yaml"
    if cfg_path.is_file():
        scenario = instantiate(OmegaConf.load(cfg_path).scenario)
    out = run_dir / "figures"
    out.mkdir(exist_ok=True)
    t = a["t"]
    paths = []

    def save(fig, name: str) -> None:
        p = out / f"{name}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*a["desired"].T, "g--", lw=1, label="desired")
    ax.plot(*a["ee"].T, "b-", lw=1.5, label="end effector")
    if scenario is not None:
        for name, box in scenario.box_list:
            for e in _cube_edges(np.asarray(box.center), np.asarray(box.half_extents)):
                ax.plot(*e.T, "r-", lw=1)
            ax.text(*box.center, name, color="r")
        for s in scenario.sphere_list:
            c = np.stack([s.position(float(x)) for x in t])
            ax.plot(*c.T, color="orange", lw=1, label=f"{s.name} centre")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)
    save(fig, "path3d")

    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for i, (axis, name) in enumerate(zip(axes, "xyz", strict=True)):
        axis.plot(t, a["desired"][:, i], "g--", label="desired")
        axis.plot(t, a["ee"][:, i], "b-", label="actual")
        axis.set_ylabel(f"{name} (m)")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")
    save(fig, "xyz")

    fig, axis = plt.subplots(figsize=(7, 3))
    axis.plot(t, a["u"])
    axis.set_xlabel("t (s)")
    axis.set_ylabel("V (V)")
    axis.legend([f"V{i + 1}" for i in range(a["u"].shape[1])], fontsize=7, ncol=4)
    save(fig, "voltages")

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    axes[0].plot(t, a["theta"])
    axes[0].set_ylabel("θ (rad)")
    axes[1].plot(t, a["theta_dot"])
    axes[1].set_ylabel("θ̇ (rad/s)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend([f"joint {i + 1}" for i in range(a["theta"].shape[1])], fontsize=7, ncol=4)
    save(fig, "joints")

    fig, axis = plt.subplots(figsize=(7, 3))
    if "object_forecast_error" in a:
        axis.plot(t, a["object_forecast_error"])
        axis.set_ylabel("max error over horizon (m)")
    else:
        axis.text(0.5, 0.5, "no moving objects in this run", ha="center", transform=axis.transAxes)
    axis.set_xlabel("t (s)")
    save(fig, "forecast_error")

    fig, axis = plt.subplots(figsize=(7, 3))
    axis.plot(t, 1e3 * a["solve_time"])
    axis.set_xlabel("t (s)")
    axis.set_ylabel("NMPC solve time (ms)")
    save(fig, "solve_time")
    log.info("wrote %d figures to %s", len(paths), out)
    return paths


def main(argv: list[str] | None = None) -> None:
    """Console script ``nnmpc-report RUN_DIR``."""
    ap = argparse.ArgumentParser(prog="nnmpc-report", description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", help="a run directory written by nnmpc-run")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        paths = write_report(args.run_dir)
    except FileNotFoundError as exc:
        raise SystemExit(f"nnmpc-report: {exc}") from exc
    for p in paths:
        logging.getLogger(__name__).info("%s", p)
