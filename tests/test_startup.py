"""Start-up and exit of ``nnmpc-run`` (README "Start-up"): what the runner imports, the
preparation made before Hydra starts is the run's (prepared once), and a console script leaves
through :func:`nnmpc.cli.exit_now` with its exit status, its exit handlers run and its output
flushed."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from nnmpc import runner
from nnmpc.cli import precheck, without_hydra
from nnmpc.rundir import register_resolvers

#: optional or heavy packages a plain closed-loop run never needs (scipy.interpolate: cubic
#: waypoints only; rerun: the recording only; casadi, mujoco: their solver or plant only)
OPTIONAL = ("scipy", "rerun", "casadi", "mujoco", "matplotlib", "torch._dynamo", "torch._inductor")

#: prints, at exit, which of OPTIONAL were imported (the line also shows that exit handlers ran
#: and stdout was flushed after them)
PROBE = ("import atexit, json, sys\n"
         "OPTIONAL = {optional!r}\n"
         "atexit.register(lambda: print('LOADED ' + json.dumps(sorted(m for m in sys.modules "
         "if m in OPTIONAL))))\n"
         "{body}\n")

FAST = ["scenario=reach", "scenario.duration=1", "progress=false"]


def _python(code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=300)


def _loaded(out: str) -> list[str]:
    lines = [ln for ln in out.splitlines() if ln.startswith("LOADED ")]
    assert len(lines) == 1, out[-2000:]
    return json.loads(lines[0].removeprefix("LOADED "))


def test_importing_the_runner_loads_no_optional_package(tmp_path):
    proc = _python(PROBE.format(optional=OPTIONAL, body="import nnmpc.runner"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _loaded(proc.stdout) == []


def test_console_run_without_recording_loads_no_optional_package(tmp_path):
    """A whole ``nnmpc-run`` (console entry, so it exits through exit_now): status 0, its summary
    on stdout, the results and runner.log complete, prepared once (before Hydra starts), and
    neither rerun nor scipy nor an unchosen solver's or plant's package imported."""
    body = ("from nnmpc import runner\n"
            "prepare, calls = runner.prepare, []\n"
            "runner.prepare = lambda cfg: calls.append(1) or prepare(cfg)\n"
            "atexit.register(lambda: print(f'PREPARED {len(calls)}'))\n"
            "from nnmpc.cli import run_main; run_main()")
    proc = _python(PROBE.format(optional=OPTIONAL, body=body), *FAST, "logger.enabled=false",
                   f"run_dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _loaded(proc.stdout) == []
    assert "PREPARED 1\n" in proc.stdout
    assert "wall_time_s" in proc.stdout  # the summary table, flushed before the process ended
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["complete"] is True and metrics["samples"] == metrics["samples_planned"]
    log = (tmp_path / "run" / "runner.log").read_text()
    assert log.rstrip().endswith(f"metrics written to {tmp_path / 'run' / 'metrics.json'}")


def test_console_script_exits_with_the_scripts_status(tmp_path):
    """A user error's status 2 comes through exit_now, its message flushed on stderr."""
    proc = _python("from nnmpc.cli import run_main; run_main()", "cost.terms.tracking.weight=-1",
                   "progress=false", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.startswith("nnmpc-run: error: ") and "cost.terms.tracking.weight=-1" in proc.stderr
    assert proc.stderr.rstrip().splitlines()[-1].startswith("nnmpc-run: nothing was run")


def test_a_profiled_console_run_keeps_its_profile(tmp_path):
    """Under cProfile the script exits through the interpreter (cProfile.run takes its
    SystemExit), so the profile is written; an os._exit would end the process with the status and
    no profile."""
    out = tmp_path / "run.prof"
    code = ("import cProfile, sys; from nnmpc.cli import run_main; "
            f"sys.argv = ['nnmpc-run', *sys.argv[1:]]; cProfile.run('run_main()', {str(out)!r})")
    proc = _python(code, "cost.terms.tracking.weight=-1", "progress=false", cwd=tmp_path)
    assert "nothing was run" in proc.stderr
    assert proc.returncode == 0 and out.exists() and out.stat().st_size > 0, proc.stderr[-2000:]


def _task_config(overrides: list[str]):
    with initialize_config_dir(config_dir=runner.CONF_DIR, version_base="1.3", job_name="nnmpc-run"):
        return without_hydra(compose("config", overrides=overrides, return_hydra_config=True))


@pytest.fixture
def fake_prepare(monkeypatch):
    """runner.prepare replaced by one that logs a warning and an info record and returns a marker."""
    calls: list[object] = []

    def prepare(cfg):
        calls.append(cfg)
        logging.getLogger("nnmpc.robot").warning("warning from prepare")
        logging.getLogger("nnmpc.robot").info("info from prepare")
        return runner.Prepared(robot=f"robot {len(calls)}")

    monkeypatch.setattr(runner, "prepare", prepare)
    yield calls
    runner._PRECHECKED.clear()
    while runner._CLAIMED:
        runner._CLAIMED.pop().discard()


def _prechecked(tmp_path: Path, monkeypatch, caplog) -> list[str]:
    """The console precheck of a fast run in tmp_path, logs captured from INFO on; its argv."""
    monkeypatch.chdir(tmp_path)
    register_resolvers()
    caplog.set_level(logging.INFO)
    argv = [*FAST, f"run_dir={tmp_path / 'run'}"]
    precheck("nnmpc-run", "config", runner._precheck, argv=argv)
    return argv


def test_precheck_preparation_is_the_runs_and_its_logs_come_after(tmp_path, monkeypatch, caplog, fake_prepare):
    argv = _prechecked(tmp_path, monkeypatch, caplog)
    assert len(fake_prepare) == 1 and "from prepare" not in caplog.text  # held, not shown yet
    prepared = runner._take_prechecked(_task_config(argv))
    assert prepared is not None and prepared.robot == "robot 1"
    assert caplog.text.count("warning from prepare") == 1 and caplog.text.count("info from prepare") == 1
    assert runner._take_prechecked(_task_config(argv)) is None  # taken once
    assert len(fake_prepare) == 1


def test_precheck_preparation_is_not_used_for_another_config(tmp_path, monkeypatch, caplog, fake_prepare):
    argv = _prechecked(tmp_path, monkeypatch, caplog)
    assert runner._take_prechecked(_task_config([*argv, "seed=1"])) is None
    assert "from prepare" not in caplog.text  # run() prepares, and logs, itself
    assert runner._PRECHECKED == []


def test_held_logs_are_shown_when_preparing_fails(caplog):
    with caplog.at_level(logging.INFO), pytest.raises(ValueError, match="bad"):
        with runner._held_logs():
            logging.getLogger("nnmpc.robot").warning("said before failing")
            assert "said before failing" not in caplog.text
            raise ValueError("bad")
    assert caplog.text.count("said before failing") == 1
    assert logging.getLogger().handlers and not any(isinstance(h, runner._Holder)
                                                    for h in logging.getLogger().handlers)


def test_resolved_config_holds_the_values_and_no_interpolation():
    register_resolvers()
    cfg = _task_config(["experiment=paper_fig6"])
    out = runner._resolved(cfg)
    values = OmegaConf.to_container(cfg, resolve=True)
    assert OmegaConf.to_container(out, resolve=False) == values  # every ${...} replaced by its value
    assert isinstance(values["solver"]["damping_factors"], list)  # a signature default's tuple, as a list
    assert OmegaConf.is_struct(out) == OmegaConf.is_struct(cfg)
    assert OmegaConf.to_container(cfg, resolve=False)["sample_time"] == "${robot.sample_time}"  # cfg untouched
