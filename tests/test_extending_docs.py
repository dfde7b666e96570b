"""The recipes of docs/extending.md work as written: their Python blocks become a module, their YAML
blocks config files on Hydra's search path, and a short run uses the new solver, cost term and
disturbance model together (the arm recipe is tests/test_new_arm.py)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import torch

import nnmpc

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
BLOCK = re.compile(r"```(python|yaml)\n(.*?)```", re.S)
CONF_PATH = re.compile(r"`(conf/[a-z_]+/[a-z_]+\.yaml)`")
ADD_TERM = re.compile(r"`(\+cost\.terms\.effort=\{[^`]*\})`")


def _blocks() -> tuple[str, dict[str, str]]:
    """The Python blocks joined, and each YAML block by the config path named last before it."""
    text = DOC.read_text()
    python, yaml, end = [], {}, 0
    for m in BLOCK.finditer(text):
        before = CONF_PATH.findall(text[end:m.start()])
        if m.group(1) == "python":
            python.append(m.group(2))
        elif before and not before[-1].startswith("conf/robot/"):
            yaml[before[-1]] = m.group(2)
        end = m.end()
    return "\n\n".join(python), yaml


def test_the_doc_names_each_config_file():
    _, yaml = _blocks()
    assert set(yaml) == {"conf/solver/projected_gradient.yaml", "conf/disturbance/half_residual.yaml"}


@pytest.fixture
def mypackage(tmp_path, monkeypatch):
    python, yaml = _blocks()
    (tmp_path / "mypackage.py").write_text(python)
    for rel, body in yaml.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("mypackage", None)


def test_a_run_with_the_documented_solver_cost_term_and_disturbance(mypackage, tmp_path):
    result = nnmpc.run([f"hydra.searchpath=[file://{mypackage / 'conf'}]", "solver=projected_gradient",
                        ADD_TERM.search(DOC.read_text()).group(1),
                        "disturbance=half_residual", "scenario=reach", "scenario.duration=2.0",
                        f"run_dir={tmp_path / 'run'}", "progress=false", "logger.enabled=false"])
    import mypackage as mine

    settings = result.metrics["settings"]
    assert result.metrics["samples"] == 4 and result.metrics["solver_iterations_mean"] == 20.0
    assert settings["solver"] == "ProjectedGradient" and settings["disturbance"] == "half_residual"
    assert "effort" in settings["cost_terms"]
    cost = mine.InputEffort(weight=2.0, u_scale=4.0)
    prediction = type("P", (), {"inputs": torch.full((2, 5, 4), 2.0)})()
    assert torch.equal(cost(prediction), torch.full((2, 5), 2.0))  # 2 · 4 · (2/4)²
