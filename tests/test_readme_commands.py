"""Every command in the README works as written: each is run (shortened with extra overrides where
it would take long), or the table says why it cannot run here. A README command missing from
the table fails the first test, so a new one cannot go untried. The default suite runs the
quick ones; ``-m slow`` (``make test-all``) runs the rest."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SHORT = ["scenario.duration=1", "progress=false"]
TINY_PRETRAIN = ["data.n_train=6", "data.n_val=3", "data.steps=12", "train.iterations=20", "train.lbfgs_iterations=2",
                 "train.multistep_iterations=2", "train.log_every=10"]


@dataclass
class Plan:
    """How the test runs a README command: ``extra`` arguments appended, ``replace`` substitutions
    in it ({run} is a finished run directory, {tmp} the test's directory), ``skip`` a reason it
    cannot run here; ``slow`` ones run with ``-m slow``."""

    extra: list[str] = field(default_factory=list)
    replace: dict[str, str] = field(default_factory=dict)
    skip: str = ""
    slow: bool = False


PLANS: dict[str, Plan] = {
    "make run": Plan(["ARGS=scenario.duration=1 progress=false run_dir={tmp}/make"], slow=True),
    "make test": Plan(skip="the test suite itself"),
    "make test-all": Plan(skip="the test suite itself"),
    'make run ARGS="experiment=paper_fig6"': Plan(
        replace={'ARGS="experiment=paper_fig6"': "ARGS=experiment=paper_fig6 scenario.duration=1 progress=false "
                                                  "run_dir={tmp}/make6"}, slow=True),
    ".venv/bin/nnmpc-run": Plan(SHORT),
    ".venv/bin/nnmpc-run scenario=reach": Plan(SHORT, slow=True),
    ".venv/bin/nnmpc-run experiment=paper_fig28 scenario.mass_delta=20": Plan(
        [*SHORT, "scenario.mass_change.time=0.5"], slow=True),
    ".venv/bin/nnmpc-run model=oracle adaptation=none solver=slsqp cost.terms.clearance=null": Plan(SHORT, slow=True),
    ".venv/bin/nnmpc-run job=open_loop profile=random duration=30": Plan(["progress=false"],
                                                                         replace={"duration=30": "duration=2"},
                                                                         slow=True),
    ".venv/bin/nnmpc-report outputs/DATE/TIME": Plan(replace={"outputs/DATE/TIME": "{run}"}),
    ".venv/bin/nnmpc-pretrain": Plan(TINY_PRETRAIN, slow=True),
    ".venv/bin/python -m train.pretrain output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt": Plan(
        TINY_PRETRAIN, replace={"nnmpc/predictors/checkpoints/": "{tmp}/"}, slow=True),
    ".venv/bin/python -m train.pretrain model.inputs=paper "
    "output.checkpoint=nnmpc/predictors/checkpoints/paper4dof_paper_inputs.pt": Plan(
        TINY_PRETRAIN, replace={"nnmpc/predictors/checkpoints/": "{tmp}/"}, slow=True),
    ".venv/bin/nnmpc-run -m adaptation=lyapunov,sgd,none experiment=paper_fig28": Plan(
        [*SHORT, "scenario.mass_change.time=0.5", "hydra.sweep.dir={tmp}/sweep"], slow=True),
    ".venv/bin/nnmpc-run -m hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=0,1,2": Plan(
        [*SHORT, "hydra.sweep.dir={tmp}/sweep"], slow=True),
    ".venv/bin/nnmpc-run -m hydra/launcher=submitit_slurm hydra.launcher.partition=cpu seed=0,1,2": Plan(
        skip="needs a SLURM cluster (hydra/launcher=submitit_local runs the same path: tests/test_runner.py)"),
    ".venv/bin/nnmpc-run experiment=panda_dynamic": Plan(SHORT, slow=True),
    ".venv/bin/nnmpc-run experiment=campaign_s2 campaign.robots=256": Plan(SHORT, replace={"=256": "=2"}),
    ".venv/bin/python benchmarks/paired.py multirun/DATE/TIME/1 multirun/DATE/TIME/0": Plan(
        skip="needs the paired campaign above (40 min on 2 cores); tests/test_paired.py runs it on two runs"),
    ".venv/bin/nnmpc-run -m experiment=campaign_s4 campaign.robots=64 seed=1 disturbance=none adaptation=lyapunov,none":
        Plan([*SHORT, "scenario.mass_change.time=0.5", "hydra.sweep.dir={tmp}/sweep"],
             replace={"=64": "=2"}, slow=True),
    ".venv/bin/nnmpc-run experiment=campaign_s4 campaign.robots=256 adaptation=none": Plan(
        [*SHORT, "scenario.mass_change.time=0.5"], replace={"=256": "=2"}, slow=True),
    ".venv/bin/nnmpc-run -m experiment=campaign_s2 campaign.robots=1024 campaign.shards=4 campaign.shard=0,1,2,3 "
    "hydra/launcher=submitit_slurm": Plan(
        [*SHORT, "hydra.sweep.dir={tmp}/shards"],
        replace={"=1024": "=4", "submitit_slurm": "joblib"}, slow=True),
    ".venv/bin/nnmpc-aggregate multirun/DATE/TIME": Plan(
        skip="needs a sharded campaign's sweep directory: tests/test_campaign.py merges shards with it"),
    ".venv/bin/python -m train.pretrain robot=panda output.checkpoint=nnmpc/predictors/checkpoints/panda.pt": Plan(
        TINY_PRETRAIN, replace={"nnmpc/predictors/checkpoints/": "{tmp}/"}, slow=True),
    ".venv/bin/nnmpc-pretrain robot=myarm output.checkpoint=myarm.pt": Plan(
        skip="a placeholder robot: tests/test_new_arm.py runs this path for a generated arm"),
    ".venv/bin/nnmpc-run robot=myarm scenario=myscenario model.checkpoint=myarm.pt": Plan(
        skip="a placeholder robot: tests/test_new_arm.py runs this path for a generated arm"),
    ".venv/bin/nnmpc-run experiment=paper_fig15 plant.backend=mujoco": Plan(SHORT),
    ".venv/bin/nnmpc-run experiment=panda_dynamic plant.backend=mujoco plant.mujoco.payload.mass=1.0": Plan(
        SHORT, slow=True),
    ".venv/bin/nnmpc-run experiment=panda_path plant.backend=mujoco cost.terms.obstacle=null cost.terms.clearance=null":
        Plan(SHORT, slow=True),
    ".venv/bin/nnmpc-run experiment=ur5_dynamic plant.backend=mujoco campaign.robots=64 "
    "'plant.mujoco.damping={uniform:[0,2]}'": Plan(
        SHORT, replace={"robots=64": "robots=2", "{uniform:[0,2]}": "{{uniform:[0,2]}}"}, slow=True),
    ".venv/bin/nnmpc-run robot=panda plant.backend=mujoco plant.mujoco.mjcf=my_panda.xml "
    "'plant.mujoco.joint_names=[j1,j2,j3,j4,j5,j6,j7]'": Plan(
        skip="needs the user's MJCF file; tests/test_mujoco_plant.py runs a user MJCF"),
    "make view RUN=outputs/DATE/TIME": Plan(skip="serves the viewer until Ctrl-C: tests/test_browser.py drives it"),
    ".venv/bin/python benchmarks/campaign.py": Plan(skip="a benchmark (minutes)"),
    ".venv/bin/python benchmarks/arm_models.py": Plan(skip="a benchmark (20 min)"),
    ".venv/bin/python benchmarks/faults.py": Plan(skip="a benchmark (minutes)"),
    ".venv/bin/python benchmarks/user_paths.py": Plan(skip="a benchmark (minutes: one subprocess per case)"),
    ".venv/bin/python benchmarks/plant.py": Plan(skip="a benchmark (minutes; timings want a quiet machine)"),
    ".venv/bin/python benchmarks/predictors.py": Plan(skip="a benchmark (minutes)"),
    ".venv/bin/python benchmarks/solver.py": Plan(skip="a benchmark (minutes)"),
    ".venv/bin/python benchmarks/experiments.py": Plan(skip="a benchmark (an hour)"),
    ".venv/bin/python benchmarks/memory.py": Plan(skip="a benchmark (25 min)"),
    ".venv/bin/rerun outputs/DATE/TIME/run.rrd": Plan(skip="opens the viewer (a GUI); `rerun rrd verify` runs instead"),
    ".venv/bin/nnmpc-run -m experiment=panda_path campaign.robots=64 seed=1 adaptation=lyapunov_residual,none "
    "'+scenario.mismatch={payload:{uniform:[0,2]},viscous_scale:{uniform:[0.5,2]},armature_scale:{uniform:[0.7,1.3]},"
    "coulomb:{uniform:[0,0.3]},pickup:{time:{uniform:[8,16]},mass:{uniform:[0,1]}}}'": Plan(
        [*SHORT, "campaign.robots=2", "hydra.sweep.dir={tmp}/sweep"],
        # braces doubled: the arguments go through str.format for {tmp}
        replace={"campaign.robots=64 ": "",
                 "'+scenario.mismatch={payload:{uniform:[0,2]},viscous_scale:{uniform:[0.5,2]},"
                 "armature_scale:{uniform:[0.7,1.3]},coulomb:{uniform:[0,0.3]},pickup:{time:{uniform:[8,16]},"
                 "mass:{uniform:[0,1]}}}'":
                 "'+scenario.mismatch={{payload:{{uniform:[0,2]}},pickup:{{time:0.5,mass:0.5}}}}'"},
        slow=True),
    ".venv/bin/nnmpc-run -m experiment=panda_family campaign.robots=16 seed=1000 adaptation=lyapunov,none": Plan(
        ["scenario.duration=5", "scenario.mismatch.pickup.time=2.0", "progress=false", "campaign.robots=2",
         "hydra.sweep.dir={tmp}/sweep"],
        replace={"campaign.robots=16 ": ""}, slow=True),
    ".venv/bin/nnmpc-run -m experiment=ur5_family campaign.robots=16 seed=1000 adaptation=lyapunov,none": Plan(
        ["scenario.duration=5", "scenario.mismatch.pickup.time=2.0", "progress=false", "campaign.robots=2",
         "hydra.sweep.dir={tmp}/sweep"],
        replace={"campaign.robots=16 ": ""}, slow=True),
    ".venv/bin/python benchmarks/scene_families.py pairs multirun/DATE/TIME/0 multirun/DATE/TIME/1": Plan(
        skip="needs the two campaigns above (an hour on 2 cores)"),
    ".venv/bin/python benchmarks/scene_families.py draws --experiment panda_family --robots 16 --seed 1000": Plan(
        skip="a benchmark (a minute); tests/test_scene_families.py checks the draws"),
    "rerun rrd verify run.rrd": Plan(replace={"rerun ": ".venv/bin/rerun ", "run.rrd": "{run}/run.rrd"}),
}


def readme_commands() -> list[str]:
    """Every command of the README: the lines of its ``bash`` blocks (comments cut) and the inline
    code spans that start with ``.venv/bin/``, ``make `` or ``rerun ``."""
    text = (ROOT / "README.md").read_text()
    out: list[str] = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        out += [c for c in (re.split(r"\s+#\s", ln)[0].strip() for ln in block.splitlines()) if c]
    out += re.findall(r"`((?:\.venv/bin/|make |rerun )[^`]*)`", text)
    return list(dict.fromkeys(out))


def test_every_readme_command_has_a_plan():
    missing = [c for c in readme_commands() if c not in PLANS]
    assert not missing, f"README commands without a plan in {__file__}: {missing}"


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("readme") / "run"
    done = subprocess.run([str(BIN / "nnmpc-run"), "scenario=reach", *SHORT, f"run_dir={d}"], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return d


def _argv(command: str, plan: Plan, run: Path, tmp: Path) -> list[str]:
    for old, new in plan.replace.items():
        command = command.replace(old, new)
    argv = shlex.split(command) + plan.extra
    argv = [a.format(run=run, tmp=tmp) for a in argv]
    return [str(ROOT / a) if a.startswith(".venv/bin/") else a for a in argv]


def _params():
    for command, plan in PLANS.items():
        marks = [pytest.mark.slow] if plan.slow else []
        if plan.skip:
            marks.append(pytest.mark.skip(reason=plan.skip))
        yield pytest.param(command, plan, marks=marks, id=command[:70])


@pytest.mark.parametrize(("command", "plan"), list(_params()))
def test_readme_command_works_as_written(command, plan, finished_run, tmp_path):
    argv = _argv(command, plan, finished_run, tmp_path)
    cwd = ROOT if argv[0] == "make" else tmp_path
    if argv[0] == "make" and subprocess.run(["make", "-q", ".venv/.nnmpc-installed"], cwd=ROOT).returncode != 0:
        pytest.skip("the venv stamp is older than pyproject.toml: `make run` would reinstall")
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{argv}\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    if "nnmpc-report" in command:
        assert len(list((finished_run / "figures").glob("*.png"))) >= 4
    if argv[0] != "make" and "nnmpc-run" in command and "-m" not in argv:
        (metrics,) = tmp_path.glob("outputs/*/*/metrics.json")
        assert json.loads(metrics.read_text())["complete"] is True
