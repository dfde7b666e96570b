"""benchmarks/paired.py: campaigns compared robot by robot (issue 20's paired bars)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import wilcoxon

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "paired.py"


def _run_dir(path: Path, rmse_cm: list[float], first: int = 0, complete: bool = True) -> Path:
    path.mkdir(parents=True)
    robots = [{"robot": first + i, "tracking_rmse_m": r / 100, "collisions": i % 2, "joint_limit_hits": 1,
               "joint_limit_violations": 0, "solver_fallbacks": 0} for i, r in enumerate(rmse_cm)]
    (path / "metrics.json").write_text(json.dumps({"complete": complete, "robots": robots}))
    return path


def _paired(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=ROOT)


def test_paired_statistics_match_an_independent_computation(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 1.0, 12)
    other = base + rng.normal(-0.05, 0.02, 12)
    a = _run_dir(tmp_path / "a", base.tolist())
    b1 = _run_dir(tmp_path / "b1", other[:5].tolist())
    b2 = _run_dir(tmp_path / "b2", other[5:].tolist(), first=5)  # a second shard of the same campaign
    out = tmp_path / "paired.json"
    r = _paired(str(a), f"{b1}+{b2}", "--json", str(out))
    assert r.returncode == 0, r.stderr
    row = json.loads(out.read_text())["rows"][f"{b1}+{b2}"]
    assert row["robots"] == 12
    assert row["median"] == pytest.approx(float(np.median(other)))
    assert row["lower_than_base"] == int((other < base).sum())
    assert row["wilcoxon_p"] == pytest.approx(float(wilcoxon(other - base).pvalue))
    assert row["collisions"] == 2 + 3 and row["joint_limit_hits"] == 12  # i % 2 per shard
    assert "b1" in r.stdout


def test_an_incomplete_run_is_refused(tmp_path):
    a = _run_dir(tmp_path / "a", [0.3, 0.4])
    b = _run_dir(tmp_path / "b", [0.3, 0.5], complete=False)
    r = _paired(str(a), str(b))
    assert r.returncode != 0 and "not a completed run" in r.stderr
