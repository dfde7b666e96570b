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
    with pytest.raises(UserError, match="a list of 'key=value' strings"):
        nnmpc.run("scenario=reach")  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("overrides", "needle"), [
    (["solver.damping_factors=[-1,nan]"], "solver.damping_factors=[-1, nan] is invalid: allowed finite factors >= 0"),
    (["solver.extra_iter=-3"], "solver.extra_iter=-3 is invalid"),
    (["seed=18446744073709551617"], "seed=18446744073709551617 is invalid: allowed an integer in 0.."),
    (["+model.inputs=all+prev"], "model.inputs='all+prev' is invalid: unexpected keyword argument 'inputs'"),
])
def test_constructor_and_seed_errors_are_user_errors_and_leave_no_directory(overrides, needle, tmp_path,
                                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserError) as info:
        nnmpc.run(["scenario=reach", *overrides])
    assert needle in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_a_dict_of_overrides_is_refused_not_silently_dropped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserError, match="a dict's values would be lost"):
        nnmpc.run({"scenario": "reach", "scenario.duration": 1})  # type: ignore[arg-type]
    with pytest.raises(UserError, match="a dict's values would be lost"):
        nnmpc.compose({"scenario": "reach"})  # type: ignore[arg-type]
    with pytest.raises(UserError, match="a list of 'key=value' strings"):
        nnmpc.run(["scenario=reach", 3])  # type: ignore[list-item]
    assert list(tmp_path.iterdir()) == []


def test_two_threads_can_run_at_once(tmp_path):
    import threading

    results: dict[int, object] = {}

    def work(i: int) -> None:
        try:
            results[i] = nnmpc.run(["scenario=reach", "scenario.duration=1", "progress=false", "logger.enabled=false",
                                    f"seed={i}"], run_dir=tmp_path / str(i))
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            results[i] = exc

    threads = [threading.Thread(target=work, args=(i,)) for i in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(isinstance(r, nnmpc.RunResult) for r in results.values()), results
    assert [results[i].metrics["samples"] for i in (0, 1)] == [2, 2]  # type: ignore[attr-defined]


def test_the_readme_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(readme_example(), "README example", "exec"), {})  # noqa: S102 - the example, as a user runs it
    assert len(list(tmp_path.glob("outputs/*/*/metrics.json"))) == 1
