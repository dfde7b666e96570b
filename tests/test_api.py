"""The Python API: ``import nnmpc`` is light, ``nnmpc.run`` returns metrics and numpy time series,
and works again in the same process (a notebook)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nnmpc
from nnmpc.errors import ConfigError, UserError

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    """The README's Python example (its first ``python`` block), as a user copies it."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "the README has no python example"
    return blocks[0]


def test_import_is_light_and_has_a_version():
    code = "import sys, nnmpc; print(nnmpc.__version__, 'torch' in sys.modules, callable(nnmpc.run))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout.split()
    assert out == ["0.1.0", "False", "True"]


def test_run_twice_in_one_process_from_overrides_and_from_a_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = nnmpc.run(["scenario=reach", "scenario.duration=1", "progress=false", "logger.enabled=false"])
    b = nnmpc.run(["scenario=reach", "scenario.duration=1.5", "progress=false", "logger.enabled=false"])
    assert a.run_dir != b.run_dir and a.run_dir.parent.parent == tmp_path / "outputs"
    assert a.metrics["samples"] == 2 and b.metrics["samples"] == 3 and a.metrics["complete"] is True
    assert isinstance(a.timeseries["theta"], np.ndarray) and a.timeseries["theta"].shape == (2, 4)
    assert np.array_equal(a.timeseries["t"], [0.0, 0.5])
    cfg = nnmpc.compose(["job=open_loop", "duration=1", "logger.enabled=false"])
    c = nnmpc.run(cfg, run_dir=tmp_path / "open")
    assert c.run_dir == tmp_path / "open" and c.metrics["samples"] == 2
    assert c.timeseries["theta"].shape == (2, 4) and c.timeseries["u"].shape == (2, 4)
    assert cfg.get("run_dir") is None  # the caller's config is left as it was


def test_errors_are_user_errors_raised_before_anything_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match="cost.terms.tracking.weight=-1"):
        nnmpc.run(["cost.terms.tracking.weight=-1"])
    with pytest.raises(UserError, match="moon_landing"):
        nnmpc.run(["scenario=moon_landing"])
    with pytest.raises(TypeError, match="a list of strings"):
        nnmpc.run("scenario=reach")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_the_readme_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(readme_example(), "README example", "exec"), {})  # noqa: S102 - the example, as a user runs it
    assert len(list(tmp_path.glob("outputs/*/*/metrics.json"))) == 1
