"""A non-editable install works: the wheel carries conf/, and every console script runs from any
working directory (built and installed offline into a fresh virtual environment that borrows the
project venv's dependencies)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "setup.py", "README.md", "nnmpc", "train", "conf")


def _sh(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd}\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    return done


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the sources (the checkout stays clean)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    _sh([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
         "-w", str(tmp / "dist"), str(src)], tmp)
    (whl,) = (tmp / "dist").glob("nnmpc-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed (no dependencies: those come from the project venv
    through a .pth line, which adds its site-packages without running its .pth files, so the
    editable install of the checkout stays out of sight)."""
    env = tmp_path_factory.mktemp("venv") / "venv"
    _sh([sys.executable, "-m", "venv", "--without-pip", str(env)], env.parent)
    py = env / "bin" / "python"
    site = Path(_sh([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], env).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "nnmpc_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    _sh([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
        env.parent)
    return env


def test_the_wheel_carries_every_config_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for yaml in (ROOT / "conf").rglob("*.yaml"):
        assert f"nnmpc/conf/{yaml.relative_to(ROOT / 'conf')}" in names, yaml
    assert "nnmpc/robot/urdf/paper4dof.urdf" in names and "nnmpc/predictors/checkpoints/paper4dof.pt" in names


def test_the_installed_package_is_the_wheel_not_the_checkout(venv, tmp_path):
    code = "import nnmpc, nnmpc.cli; print(nnmpc.__file__); print(nnmpc.cli.conf_dir()); print(nnmpc.__version__)"
    out = _sh([str(venv / "bin" / "python"), "-c", code], tmp_path).stdout.split()
    assert Path(out[0]).is_relative_to(venv) and Path(out[1]).is_relative_to(venv), out
    assert out[1].endswith("nnmpc/conf") and out[2] == "0.1.0"


@pytest.mark.parametrize("script", ["nnmpc-run", "nnmpc-pretrain", "nnmpc-report"])
def test_every_console_script_helps_from_any_directory(venv, tmp_path, script):
    done = _sh([str(venv / "bin" / script), "--help"], tmp_path)
    assert script in done.stdout
    assert list(tmp_path.iterdir()) == []  # --help writes nothing


def test_a_two_sample_run_from_another_directory(venv, tmp_path):
    _sh([str(venv / "bin" / "nnmpc-run"), "scenario=reach", "scenario.duration=1", "progress=false"], tmp_path)
    (run_dir,) = tmp_path.glob("outputs/*/*")
    assert json.loads((run_dir / "metrics.json").read_text())["samples"] == 2
    assert {"config.yaml", "run.rrd", "timeseries.npz"} <= {p.name for p in run_dir.iterdir()}
