"""The code's shape, read with :mod:`ast` (nothing is imported): no function longer than 80
lines and no constructor with more than 12 parameters in ``nnmpc/``, ``train/`` and
``benchmarks/`` (options group into dataclasses such as
:class:`~nnmpc.mpc.solvers.gauss_newton.GaussNewtonOptions`); and no config file that states a
default its target's signature states already (``${nnmpc.default:}`` reads it from there).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf

from nnmpc.params import defaults_of

ROOT = Path(__file__).resolve().parents[1]
TREES = ("nnmpc", "train", "benchmarks")
MAX_LINES = 80
MAX_PARAMETERS = 12

#: literal values a config keeps although its target's default is the same: the code reads them
#: from the file without composing it (the packaged robot's name, the model's kind)
LITERAL = {("robot", "urdf"), ("model", "kind")}


def _functions() -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    out = []
    for tree in TREES:
        for path in sorted((ROOT / tree).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    out.append((rel, node))
    return out


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Named parameters, ``self`` and ``cls`` left out (``*args``, ``**kwargs`` are one each)."""
    a = fn.args
    names = [p.arg for p in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    names += [p.arg for p in (a.vararg, a.kwarg) if p is not None]
    return len([n for n in names if n not in ("self", "cls")])


def test_no_function_is_longer_than_80_lines():
    long = [f"{rel}:{fn.lineno} {fn.name} ({fn.end_lineno - fn.lineno + 1} lines)" for rel, fn in _functions()
            if fn.end_lineno - fn.lineno + 1 > MAX_LINES]
    assert long == [], long


def test_no_constructor_takes_more_than_12_parameters():
    wide = [f"{rel}:{fn.lineno} ({_parameters(fn)} parameters)" for rel, fn in _functions()
            if fn.name == "__init__" and _parameters(fn) > MAX_PARAMETERS]
    assert wide == [], wide


def test_the_shape_checks_see_a_long_function_and_a_wide_constructor():
    src = "class A:\n    def __init__(self, " + ", ".join(f"p{i}" for i in range(13)) + "):\n" + \
        "        x = 0\n" * 81
    fn = next(n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.FunctionDef))
    assert _parameters(fn) == 13 and fn.end_lineno - fn.lineno + 1 == 82


def _target_nodes(node, path=""):
    if isinstance(node, DictConfig):
        if "_target_" in node:
            yield path, node
        for key in node:
            child = node._get_node(key)
            yield from _target_nodes(child, f"{path}.{key}" if path else str(key))


def _same(value, default) -> bool:
    default = list(default) if isinstance(default, tuple) else default
    if isinstance(value, bool) or isinstance(default, bool):
        return type(value) is type(default) and value == default
    return value == default


def repeated_defaults(path: Path, root: Path = ROOT / "conf") -> list[str]:
    """``file: key = value`` for every literal of a ``_target_`` node equal to the target's default
    (``file`` relative to ``root``)."""
    group = path.parent.name
    out = []
    for node_path, node in _target_nodes(OmegaConf.load(path)):
        try:
            defaults = defaults_of(get_object(str(node["_target_"])))
        except (ImportError, AttributeError, ValueError):
            continue
        raw = OmegaConf.to_container(node, resolve=False)
        for key, value in raw.items():
            if key.startswith("_") or key not in defaults or (group, key) in LITERAL:
                continue
            if isinstance(value, str) and value.startswith("${"):
                continue
            if _same(value, defaults[key]):
                out.append(f"{path.relative_to(root)}: {node_path + '.' if node_path else ''}{key} = {value!r}")
    return out


CONFIGS = sorted((ROOT / "conf").rglob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[str(p.relative_to(ROOT / "conf")) for p in CONFIGS])
def test_no_config_repeats_a_signature_default(path):
    assert repeated_defaults(path) == []


def test_a_repeated_default_is_flagged(tmp_path):
    solver = tmp_path / "solver"
    solver.mkdir()
    path = solver / "x.yaml"
    path.write_text("_target_: nnmpc.mpc.solvers.ProjectedGaussNewton\nmax_iter: 4\ntol: 1.0e-3\n"
                    "gtol: ${nnmpc.default:}\n")
    assert repeated_defaults(path, tmp_path) == ["solver/x.yaml: max_iter = 4"]


def test_the_default_resolver_reads_the_signature():
    from hydra import compose, initialize_config_dir

    from nnmpc.mpc.costs import TrackingCost
    from nnmpc.mpc.solvers.gauss_newton import GaussNewtonOptions
    from nnmpc.runner import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["solver.max_iter=7"])
    assert cfg.solver.max_iter == 7 and cfg.solver.tol == GaussNewtonOptions().tol
    assert list(cfg.solver.damping_factors) == list(GaussNewtonOptions().damping_factors)
    assert cfg.cost.terms.tracking.d_max == defaults_of(TrackingCost)["d_max"]
    unknown = OmegaConf.create({"_target_": "nnmpc.mpc.costs.TrackingCost", "nope": "${nnmpc.default:}",
                                "weight": "${nnmpc.default:}"})
    assert OmegaConf.to_container(unknown, resolve=True) == {"_target_": "nnmpc.mpc.costs.TrackingCost",
                                                            "nope": None, "weight": 10.0}
    lost = OmegaConf.create({"_target_": "nnmpc.no_such.Thing", "weight": "${nnmpc.default:}"})
    assert lost.weight is None  # its instantiation names the target
