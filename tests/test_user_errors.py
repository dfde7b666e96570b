"""User errors reach a console user as one block on stderr, exit status 2, no traceback, and no
run directory; debug=true or HYDRA_FULL_ERROR=1 shows the traceback; bugs keep theirs."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from nnmpc import runner
from nnmpc.cli import precheck
from nnmpc.errors import ConfigError, UserError, find_user_error, format_user_error
from nnmpc.rundir import register_resolvers

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]

CASES = [
    (["cost.terms.tracking.weight=-1"], "cost.terms.tracking.weight=-1 is invalid: allowed >= 0"),
    (["scenario=moon_landing"], "Could not find 'scenario/moon_landing'"),
    (["scenario.durationn=3"], "scenario.durationn"),
    (["+scenario.foo=1"], "unexpected keyword argument 'foo'"),
    (["sample_time=abc"], "sample_time='abc' is invalid"),
    (["seed=0,1"], "Ambiguous value for argument 'seed=0,1'"),
    (["+scenario.faults.solver_fault_at=abc"], "scenario.faults.solver_fault_at='abc' is invalid"),
    (["+scenario.faults.joint_spike={time:1.0,joint:0}"], "scenario.faults.joint_spike.joint=0 is invalid"),
    (["+scenario.faults.motor_gain_loss={time:1.0,joint:9}"], "scenario.faults.motor_gain_loss.joint=9"),
    (["+scenario.faults.joint_dropout=[[0,4]]"], "scenario.faults.joint_dropout[0]=[0, 4] is invalid"),
    (["scenario.theta0=[0,0.6,-3.5,0.6]"], "scenario.theta0[2]=-3.5 is invalid"),
    (["scenario=reach", "scenario.reference.point=[8,0,0]"], "is out of reach"),
    (["scenario=reach", "scenario.duration=0.3"], "scenario.duration=0.3 is invalid"),
    (["job=open_loop", "plant.theta0=[nan,0,0,0]"], "plant.theta0="),
    (["adaptation.lam=[0.9,0.9]"], "adaptation.lam=[0.9, 0.9] is invalid: allowed a scalar or 4 values"),
    (["experiment=paper_fig28", "scenario.mass_delta=-5"], "scenario.mass_delta=-5.0 is invalid"),
    (["logger.connect=rerun+http://127.0.0.1:9/proxy"], "logger.connect="),
    (["robot.urdf=no_such_robot"], "robot.urdf"),
    (["robot.gear_ratios=[0.01,0.01]"], "robot.gear_ratios"),
    (["model.checkpoint=/"], "is a directory"),
    # constructor checks, run by prepare() before anything is written (issue 19)
    (["solver.damping_factors=[-1,nan]"], "solver.damping_factors=[-1, nan] is invalid: allowed finite factors >= 0"),
    (["solver.damping_factors=[-1,2]"], "solver.damping_factors=[-1, 2] is invalid"),
    (["solver.extra_iter=-3"], "solver.extra_iter=-3 is invalid: allowed an integer >= 0"),
    (["+model.inputs=all+prev"], "model.inputs='all+prev' is invalid: unexpected keyword argument 'inputs'"),
    # unbounded numbers, each with its bound and what it would need
    (["campaign.robots=1000000000"], "campaign.robots=1000000000 is invalid: allowed at most"),
    (["mpc.horizon=100000"], "mpc.horizon=100000 is invalid: allowed an integer in 1..1000"),
    (["plant.substeps=1000000000"], "RK4 steps in all (about"),
    (["solver.multi_start=10000000"], "solver.multi_start=10000000 is invalid: allowed an integer in 1..1024"),
    (["torch_threads=100000"], "torch_threads=100000 is invalid: allowed an integer in 1.."),
    (["seed=18446744073709551617"], "seed=18446744073709551617 is invalid: allowed an integer in 0..9223372036"),
    # non-finite and overflowing values
    (["solver.curvature_floor=nan"], "solver.curvature_floor=nan is invalid: allowed a finite number"),
    (["cost.terms.tracking.weight=1e308"], "cost.terms.tracking.weight=1e+308 is invalid: allowed >= 0 (Q) (a number "
                                           "of magnitude <= 1e+100)"),
    (["scenario.reference.speed=inf"], "scenario.reference.speed=inf is invalid"),
]


def _precheck(argv: list[str]) -> None:
    register_resolvers()
    precheck("nnmpc-run", "config", runner._precheck, argv=argv)


@pytest.mark.parametrize(("argv", "needle"), CASES, ids=[" ".join(c[0]) for c in CASES])
def test_user_error_is_one_block_exit_2_and_writes_nothing(argv, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as info:
        _precheck([*argv, "progress=false"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("nnmpc-run: error: ") and needle in err, err
    assert "Traceback" not in err and err.rstrip().splitlines()[-1].startswith("nnmpc-run: nothing was run")
    assert list(tmp_path.iterdir()) == []


def test_hydra_full_error_raises_the_error_itself(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ConfigError, match="cost.terms.tracking.weight"):
        _precheck(["cost.terms.tracking.weight=-1"])
    monkeypatch.delenv("HYDRA_FULL_ERROR")
    with pytest.raises(ConfigError, match="cost.terms.tracking.weight"):
        _precheck(["cost.terms.tracking.weight=-1", "debug=true"])


def test_a_bug_is_not_a_user_error():
    assert find_user_error(RuntimeError("bug")) is None
    assert find_user_error(ValueError("bug")) is None
    wrapped = RuntimeError("outer")
    wrapped.__cause__ = ConfigError("x=1 is invalid")
    assert isinstance(find_user_error(wrapped), ConfigError)


def test_the_block_indents_every_line_after_the_first():
    text = format_user_error(UserError("invalid config:\n  a=1 is invalid\nb=2 is invalid"), "prog")
    assert text.splitlines()[:3] == ["prog: error: invalid config:", "  a=1 is invalid", "  b=2 is invalid"]
    one = format_user_error(ConfigError("invalid config:\n  a=1 is invalid: allowed > 1"), "prog")
    assert one.splitlines()[0] == "prog: error: invalid config: a=1 is invalid: allowed > 1"


def _cli(args: list[str], cwd: Path, env: dict[str, str] | None = None, exe: str = "nnmpc-run"):
    full = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"} | (env or {})
    return subprocess.run([str(BIN / exe), *args], cwd=cwd, capture_output=True, text=True, timeout=300, env=full)


def test_console_script_user_error(tmp_path):
    done = _cli(["cost.terms.tracking.weight=-1", "scenario.duration=1"], tmp_path)
    assert done.returncode == 2
    assert done.stderr.startswith("nnmpc-run: error: invalid config: cost.terms.tracking.weight=-1 is invalid: "
                                  "allowed >= 0 (Q)\n")
    assert "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_user_error_found_during_the_run_leaves_no_run_directory(tmp_path):
    done = _cli(["scenario=reach", "scenario.duration=1", "progress=false", "solver._target_=nnmpc.no_such.Solver"],
                tmp_path)
    assert done.returncode == 2, done.stderr[-3000:]
    assert "nnmpc-run: error: solver: Error locating target 'nnmpc.no_such.Solver'" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "outputs").exists()


def test_internal_error_keeps_its_traceback(tmp_path):
    code = textwrap.dedent("""
        import sys
        import nnmpc.runner as r
        def boom(cfg):
            raise RuntimeError("a bug in nnmpc")
        r.prepare = boom
        sys.argv = ["nnmpc-run", "scenario.duration=1"]
        r.main()
    """)
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and "Traceback" in done.stderr and "RuntimeError: a bug in nnmpc" in done.stderr
    assert "nnmpc-run: error" not in done.stderr


def test_pretrain_user_error(tmp_path):
    done = _cli(["train.iterations=-5", "model.hidden=0"], tmp_path, exe="nnmpc-pretrain")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    lines = done.stderr.splitlines()
    assert lines[0] == "nnmpc-pretrain: error: invalid pretraining config:"  # two keys: one line each
    assert any(ln.strip().startswith("train.iterations=-5 is invalid") for ln in lines)
    assert any(ln.strip().startswith("model.hidden=0 is invalid") for ln in lines)
    assert list(tmp_path.iterdir()) == []


def _main_in_process(monkeypatch, argv: list[str]) -> None:
    import signal

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}  # main() installs its own
    monkeypatch.setattr(sys, "argv", ["nnmpc-run", *argv])
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    try:
        runner.main()
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)


def test_a_run_whose_controller_did_not_control_exits_3_and_says_why(tmp_path, monkeypatch, capsys):
    from nnmpc.errors import EXIT_NOT_CONTROLLED

    with pytest.raises(SystemExit) as info:
        _main_in_process(monkeypatch, ["scenario=reach", "scenario.duration=2", "progress=false",
                                       "logger.enabled=false", f"run_dir={tmp_path}",
                                       "+scenario.faults.solver_fault_at=[0,0.5,1.0]"])
    assert info.value.code == EXIT_NOT_CONTROLLED
    err = capsys.readouterr().err
    assert ("nnmpc-run: the controller did not control: the solver failed (fell back to the previous plan) at 3 "
            "of 4 samples") in err and "Traceback" not in err
    m = __import__("json").loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is True  # complete is about completeness; health about control
    assert m["health"]["controlled"] is False and m["health"]["solver_failure_share"] == 0.75


def test_health_verdict_of_the_time_series():
    import numpy as np

    from nnmpc.sim.metrics import health

    k = 10
    base = {"t": np.arange(k) * 0.5, "theta": np.zeros((k, 4)), "theta_dot": np.zeros((k, 4)), "u": np.zeros((k, 4)),
            "fallback": np.zeros(k), "held": np.zeros(k)}
    ok = health(base)
    assert ok["controlled"] is True and ok["reason"] is None and ok["solver_failure_share"] == 0.0
    assert health({**base, "fallback": (np.arange(k) < 5).astype(float)})["controlled"] is True  # half: still ok
    failed = health({**base, "fallback": (np.arange(k) < 6).astype(float)})
    assert failed["controlled"] is False and failed["solver_failure_share"] == 0.6
    assert failed["reason"] == "the solver failed (fell back to the previous plan) at 6 of 10 samples"
    held = health({**base, "held": np.ones(k)})
    assert held["controlled"] is False and "held) at 10 of 10 samples" in held["reason"]
    theta = base["theta"].copy()
    theta[7, 2] = np.nan
    bad = health({**base, "theta": theta})
    assert bad["controlled"] is False and bad["nonfinite_share"] == 0.1


@pytest.mark.parametrize("delay", [0.5, 1.0])
def test_ctrl_c_during_start_up_exits_130_with_one_line(delay, tmp_path):
    import signal
    import time

    code = "from nnmpc.cli import run_main; run_main()"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    proc = subprocess.Popen([sys.executable, "-c", code, "scenario=reach", "scenario.duration=1", "progress=false"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nnmpc-run: interrupted"), lines
    assert not (tmp_path / "outputs").exists()
