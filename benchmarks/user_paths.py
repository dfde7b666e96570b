"""Issue 10's user paths, each as a user meets it: the console scripts run as subprocesses from a
scratch working directory, and the table gives, per case, the exit status, whether a traceback
was shown, whether a run directory was left behind, and the first line of the message (or what
the check found). Cases whose remedy is the closed loop's (issue 10 item 4) say so.

    .venv/bin/python benchmarks/user_paths.py            # ~5 min on a shared 2-core machine
    .venv/bin/python benchmarks/user_paths.py -k lock    # only cases whose name contains "lock"

Prints a Markdown table and writes ``benchmarks/results/user_paths.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
RUN = str(BIN / "nnmpc-run")
PRETRAIN = str(BIN / "nnmpc-pretrain")
REPORT = str(BIN / "nnmpc-report")
QUIET = ["progress=false"]
TINY_PRETRAIN = ["data.n_train=6", "data.n_val=3", "data.steps=12", "train.iterations=20", "train.lbfgs_iterations=2",
                 "train.multistep_iterations=2", "train.log_every=10"]


@dataclass
class Outcome:
    rc: int | str
    message: str
    traceback: bool = False
    dirs_left: int | str = "-"


def _first_line(stderr: str) -> str:
    lines = [ln.strip() for ln in stderr.replace("\r", "\n").splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith(("nnmpc-", "Traceback", "Error", "usage:")):
            return ln
    return lines[-1] if lines else ""


def _entries(work: Path) -> int:
    """Everything under the scratch directory's ``outputs/`` (run directories and their parents)."""
    return sum(1 for _ in (work / "outputs").rglob("*")) if (work / "outputs").exists() else 0


def sh(cmd: list[str], work: Path, timeout: float = 600, env: dict[str, str] | None = None) -> Outcome:
    before = _entries(work)
    done = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})
    if done.returncode == 0:
        return Outcome(0, _summary(done.stdout + done.stderr))
    return Outcome(done.returncode, _first_line(done.stderr), "Traceback" in done.stderr, _entries(work) - before)


def _summary(stdout: str) -> str:
    written = [ln for ln in stdout.splitlines() if "checkpoint written to" in ln]
    if written:
        return written[-1].split(" - ", 1)[-1][:160]
    rows = dict(ln.split(None, 1) for ln in stdout.splitlines() if len(ln.split(None, 1)) == 2)
    keys = [k for k in ("complete", "samples", "solver_fallbacks", "measurement_holds") if k in rows]
    return ", ".join(f"{k}={rows[k].strip()}" for k in keys) or (stdout.strip().splitlines() or [""])[0][:100]


def verify_rrd(path: Path) -> bool:
    done = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(path)], capture_output=True, text=True)
    return done.returncode == 0


def _wait_for(path: Path, timeout: float = 180) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists():
            return True
        time.sleep(0.2)
    return False


# --- the special cases ---------------------------------------------------------------------------


def two_runs_same_second(work: Path) -> Outcome:
    cmd = [RUN, "scenario=reach", "scenario.duration=2", *QUIET]
    procs = [subprocess.Popen(cmd, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in (0, 1)]
    rcs = [p.wait(timeout=300) for p in procs]
    dirs = sorted(work.glob("outputs/*/*"))
    ok = [json.loads((d / "metrics.json").read_text())["samples"] == 4 and verify_rrd(d / "run.rrd") for d in dirs]
    return Outcome(f"{rcs[0]}, {rcs[1]}", f"{len(dirs)} run directories ({', '.join(d.name for d in dirs)}); "
                   f"metrics complete and run.rrd verified in {sum(ok)}")


def rerun_into_finished_dir(work: Path) -> Outcome:
    d = work / "finished"
    first = sh([RUN, "scenario=reach", "scenario.duration=1", f"run_dir={d}", *QUIET], work)
    again = sh([RUN, "scenario=reach", "scenario.duration=1.5", f"run_dir={d}", *QUIET], work)
    over = sh([RUN, "scenario=reach", "scenario.duration=1.5", f"run_dir={d}", "overwrite=true", *QUIET], work)
    samples = json.loads((d / "metrics.json").read_text())["samples"]
    return Outcome(f"{first.rc}, {again.rc}, {over.rc}", f"again: {again.message} | overwrite=true: "
                   f"samples={samples}", again.traceback)


def second_process_same_dir(work: Path) -> Outcome:
    d = work / "busy"
    proc = subprocess.Popen([RUN, "scenario=rectangle_static", f"run_dir={d}", *QUIET], cwd=work,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(d / "run.rrd")
        second = sh([RUN, "scenario=reach", f"run_dir={d}", *QUIET], work)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    return second


def interrupts(work: Path, signals: list[int], name: str) -> Outcome:
    d = work / name
    proc = subprocess.Popen([RUN, "scenario=rectangle_static", f"run_dir={d}", *QUIET], cwd=work,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(d / "run.rrd")
    time.sleep(3.0)
    for s in signals:
        proc.send_signal(s)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=120)
    m = d / "metrics.json"
    have = [f for f in ("metrics.json", "timeseries.npz") if (d / f).exists()]
    complete = json.loads(m.read_text()).get("complete") if m.exists() else None
    rrd = "verified" if (d / "run.rrd").exists() and verify_rrd(d / "run.rrd") else "not verified"
    return Outcome(proc.returncode, f"kept: {', '.join(have) or 'nothing'} (complete={complete}); run.rrd {rrd}; "
                   f"{_first_line(err)}", "Traceback" in err)


def sigkill(work: Path) -> Outcome:
    d = work / "killed"
    proc = subprocess.Popen([RUN, "scenario=rectangle_static", f"run_dir={d}", *QUIET], cwd=work,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(d / "run.rrd")
    time.sleep(15.0)
    proc.kill()
    proc.communicate(timeout=60)
    have = [f for f in ("metrics.json", "timeseries.npz") if (d / f).exists()]
    rrd = "verified" if verify_rrd(d / "run.rrd") else "not verified"
    return Outcome(proc.returncode, f"after 15 s: kept {', '.join(have) or 'no metrics, no time series'}; "
                   f"run.rrd {rrd}")


def _checkpoint(work: Path, edit: Callable[[dict], None], name: str) -> Path:
    import torch

    from nnmpc.predictors.checkpoint import default_checkpoint_path

    ckpt = torch.load(default_checkpoint_path(), weights_only=True)
    edit(ckpt)
    path = work / name
    torch.save(ckpt, path)
    return path


def nan_checkpoint(work: Path) -> Outcome:
    def poison(c: dict) -> None:
        c["state_dict"]["W1"][0, 0, 0] = float("nan")

    path = _checkpoint(work, poison, "nan.pt")
    return sh([RUN, "scenario=reach", "scenario.duration=2", f"model.checkpoint={path}", *QUIET], work)


def checkpoint_without_robot(work: Path) -> Outcome:
    path = _checkpoint(work, lambda c: c.pop("robot"), "norobot.pt")
    return sh([RUN, "scenario=reach", "scenario.duration=2", f"model.checkpoint={path}", *QUIET], work)


def obstacle_through_arm(work: Path) -> Outcome:
    import torch

    from nnmpc.robot import build_robot

    ee = build_robot().kinematics.ee_position(torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=torch.float64))[0]
    center = "[" + ",".join(f"{x:.3f}" for x in ee.tolist()) + "]"
    return sh([RUN, "scenario=rectangle_static", f"scenario.boxes.cube_a.center={center}", *QUIET], work)


def report_on_corrupt_npz(work: Path) -> Outcome:
    d = work / "corrupt"
    sh([RUN, "scenario=reach", "scenario.duration=1", f"run_dir={d}", *QUIET], work)
    (d / "timeseries.npz").write_bytes(b"not an npz")
    return sh([REPORT, str(d)], work)


def file_modes(work: Path) -> Outcome:
    d = work / "modes"
    out = sh([RUN, "scenario=reach", "scenario.duration=1", f"run_dir={d}", *QUIET], work)
    modes = {f: oct((d / f).stat().st_mode & 0o777) for f in ("config.yaml", "metrics.json", "timeseries.npz",
                                                               "run.rrd")}
    mask = os.umask(0o022)
    os.umask(mask)
    return Outcome(out.rc, ", ".join(f"{k} {v}" for k, v in modes.items()) + f" (umask {oct(mask)})")


def python_api(work: Path) -> Outcome:
    code = ("import sys, nnmpc; light = 'torch' not in sys.modules; "
            "a = nnmpc.run(['scenario=reach', 'scenario.duration=1', 'progress=false']); "
            "b = nnmpc.run(['scenario=reach', 'scenario.duration=1.5', 'progress=false']); "
            "print(nnmpc.__version__, light, a.metrics['samples'], b.metrics['samples'], "
            "a.timeseries['theta'].shape, a.run_dir != b.run_dir)")
    done = subprocess.run([sys.executable, "-c", code], cwd=work, capture_output=True, text=True, timeout=300)
    return Outcome(done.returncode, "version, import light, samples a/b, theta shape, distinct dirs: "
                   + (done.stdout.strip() or _first_line(done.stderr)), "Traceback" in done.stderr)


def pytest_file(name: str) -> Callable[[Path], Outcome]:
    def case(work: Path) -> Outcome:
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(ROOT / "tests" / name)]
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
        return Outcome(done.returncode, (done.stdout.strip().splitlines() or [""])[-1])
    return case


# --- the table -------------------------------------------------------------------------------------

Cmd = list[str]
CASES: list[tuple[str, Cmd | Callable[[Path], Outcome], str]] = [
    ("nnmpc-pretrain --help (any directory)", [PRETRAIN, "--help"], ""),
    ("nnmpc-run --help", [RUN, "--help"], ""),
    ("nnmpc-report --help", [REPORT, "--help"], ""),
    ("nnmpc-pretrain, tiny, from another directory", [PRETRAIN, *TINY_PRETRAIN], ""),
    ("wheel: pip install . into a fresh venv, scripts from another directory", pytest_file("test_packaging.py"), ""),
    ("two runs started in the same second", two_runs_same_second, ""),
    ("re-run into a finished run_dir (then overwrite=true)", rerun_into_finished_dir, ""),
    ("a second live process on the same run_dir", second_process_same_dir, ""),
    ("logger.connect=rerun+http://127.0.0.1:9/proxy",
     [RUN, "scenario=reach", "scenario.duration=1", "logger.connect=rerun+http://127.0.0.1:9/proxy", *QUIET],
     "a viewer lost mid-run: the loop's"),
    ("one Ctrl-C mid-run", lambda w: interrupts(w, [signal.SIGINT], "ctrl_c"), ""),
    ("three Ctrl-C in 0.1 s mid-run", lambda w: interrupts(w, [signal.SIGINT] * 3, "ctrl_c3"), ""),
    ("SIGTERM mid-run", lambda w: interrupts(w, [signal.SIGTERM], "sigterm"), ""),
    ("SIGKILL mid-run", sigkill, "the loop's: periodic snapshots"),
    ("config error (cost.Q=-1)", [RUN, "cost.Q=-1", *QUIET], ""),
    ("config error with debug=true", [RUN, "cost.Q=-1", "debug=true", *QUIET], ""),
    ("config error with HYDRA_FULL_ERROR=1", [RUN, "cost.Q=-1", *QUIET], "env"),
    ("unknown group option (scenario=moon_landing)", [RUN, "scenario=moon_landing"], ""),
    ("misspelt key (scenario.durationn=3)", [RUN, "scenario.durationn=3"], ""),
    ("unknown scenario key (+scenario.foo=1)", [RUN, "+scenario.foo=1"], ""),
    ("sample_time=abc", [RUN, "sample_time=abc"], ""),
    ("solver faults off the grid: solver_fault_at=[1.2,1.7]",
     [RUN, "scenario=rectangle_dynamic", "scenario.duration=3", "+scenario.faults.solver_fault_at=[1.2,1.7]", *QUIET],
     ""),
    ("joint spike on joint 0", [RUN, "+scenario.faults.joint_spike={time:1.0,joint:0}"], ""),
    ("motor gain loss on joint 9", [RUN, "+scenario.faults.motor_gain_loss={time:1.0,joint:9}"], ""),
    ("solver_fault_at=abc", [RUN, "+scenario.faults.solver_fault_at=abc"], ""),
    ("joint_dropout=[[0,4]] (covers sample 0)", [RUN, "+scenario.faults.joint_dropout=[[0,4]]"], ""),
    ("obstacle_dropout=[[1.1,1.2]] (no sample in it)", [RUN, "+scenario.faults.obstacle_dropout=[[1.1,1.2]]"], ""),
    ("theta0 beyond the joint limits", [RUN, "scenario.theta0=[0,0.6,-3.5,0.6]"], ""),
    ("an obstacle through the arm at t = 0", obstacle_through_arm, ""),
    ("a target 8 m away", [RUN, "scenario=reach", "scenario.reference.point=[8,0,0]"], ""),
    ("checkpoint with NaN weights", nan_checkpoint, ""),
    ("checkpoint dict without 'robot'", checkpoint_without_robot, ""),
    ("model.checkpoint=<a directory>", [RUN, "scenario=reach", "model.checkpoint=/tmp"], ""),
    ("scenario.duration shorter than one sample", [RUN, "scenario=reach", "scenario.duration=0.3"], ""),
    ("NaN start angle, open loop", [RUN, "job=open_loop", "plant.theta0=[nan,0,0,0]"], ""),
    ("train.iterations=-5", [PRETRAIN, "train.iterations=-5"], ""),
    ("adaptation.lam=[0.9,0.9] (4 joints)", [RUN, "adaptation.lam=[0.9,0.9]"], ""),
    ("experiment=paper_fig28 scenario.mass_delta=-5", [RUN, "experiment=paper_fig28", "scenario.mass_delta=-5"], ""),
    ("import nnmpc; nnmpc.run twice in one process", python_api, ""),
    ("output files readable", file_modes, ""),
    ("nnmpc-report on a corrupt timeseries.npz", report_on_corrupt_npz, "nnmpc-report (not this branch)"),
    ("every README command", pytest_file("test_readme_commands.py"), ""),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only cases whose name contains this")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="nnmpc-user-paths-") as tmp:
        for i, (name, what, note) in enumerate(CASES):
            if args.k and args.k not in name:
                continue
            work = Path(tmp) / f"case{i}"
            work.mkdir()
            t0 = time.perf_counter()
            if callable(what):
                out = what(work)
            else:
                out = sh(what, work, env={"HYDRA_FULL_ERROR": "1"} if note == "env" else None)
            rows.append({"case": name, "exit": out.rc, "traceback": "yes" if out.traceback else "no",
                         "dirs_left": out.dirs_left, "message": out.message[:160],
                         "note": "" if note == "env" else note, "seconds": round(time.perf_counter() - t0, 1)})
            print(f"[{time.perf_counter() - t0:5.1f} s] {name}: {out.rc} {out.message[:100]}", file=sys.stderr)
    print("| case | exit | traceback | left in outputs/ (errors) | first line / what was found | note |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        msg = str(r["message"]).replace("|", "\\|")
        print(f"| {r['case']} | {r['exit']} | {r['traceback']} | {r['dirs_left']} | {msg} | {r['note']} |")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _common import write_json

    print(f"\nJSON: {write_json('user_paths', {'cases': rows})}")


if __name__ == "__main__":
    main()
