"""The package's import graph: no cycle, and no import from a lower layer to a higher one.

The graph is read from the source with :mod:`ast` (nothing is imported), over every import
statement of ``nnmpc``: at module level, in function bodies and under ``TYPE_CHECKING`` alike,
since each is a dependency of the module that holds it.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "nnmpc"

#: The layers, lowest first: a top-level module or subpackage of ``nnmpc`` may import only from
#: strictly lower layers (never from its own layer's other members, nor from above).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "io", "linalg", "params"),       # user errors, atomic files, row-invariant products, key rules
    ("runspec",),                               # the run's shape: n, T, N_P, N_C, u_max
    ("robot", "geometry"),                      # the arm and its plant, distances
    ("scenarios",),                             # what the world does (plant mismatch included)
    ("predictors", "adaptation"),               # prediction models, online laws
    ("estimation",),                            # disturbance estimates (on a predictor)
    ("mpc",),                                   # the NMPC problem and its solvers
    ("controller",),                            # the adaptive NMPC controller
    ("sim",),                                   # the world of B robots, the loops, campaigns, observers
    ("viz",),                                   # the recording: an observer of the loop (sim imports no viz)
    ("cli", "rundir", "validation"),            # command-line plumbing, run directories, config checks
    ("runner",),                                # nnmpc-run
    ("api", "aggregate"),                       # nnmpc.run, nnmpc-aggregate
    ("report",),                                # nnmpc-report
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every ``nnmpc`` module or name an import statement of ``path`` names (absolute form)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            out.update(f"{module}.{a.name}" for a in node.names)
    return {t for t in out if t == "nnmpc" or t.startswith("nnmpc.")}


def _graph() -> dict[str, set[str]]:
    """Module → the ``nnmpc`` modules it imports (a name imported from a module counts as that module)."""
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}

    def owner(target: str) -> str:
        while target not in files:
            target = target.rpartition(".")[0]
        return target

    return {m: {owner(t) for t in _imports(p)} - {m} for m, p in files.items()}


def _top(module: str) -> str:
    return module.split(".")[1] if "." in module else ""


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _top_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Top-level module or subpackage → those it imports (the root ``nnmpc`` package left out)."""
    out: dict[str, set[str]] = defaultdict(set)
    for a, targets in graph.items():
        for b in targets:
            ta, tb = _top(a), _top(b)
            if ta and tb and ta != tb:
                out[ta].add(tb)
    return dict(out)


def test_every_top_level_module_has_a_layer():
    tops = {_top(m) for m in _graph()} - {""}
    placed = [name for layer in LAYERS for name in layer]
    assert len(placed) == len(set(placed))
    assert tops == set(placed), f"unplaced: {sorted(tops - set(placed))}; gone: {sorted(set(placed) - tops)}"


def test_no_cycle_between_top_level_modules():
    assert _cycles(_top_graph(_graph())) == []


def test_no_cycle_between_modules():
    """Within packages too; a package's ``__init__`` (which re-exports its modules) is left out,
    since importing a name from it is importing the module that defines it."""
    graph = _graph()
    packages = {m for m in graph if (PACKAGE.parent / m.replace(".", "/")).is_dir()}
    inner = {a: targets - packages for a, targets in graph.items() if a not in packages}
    assert _cycles(inner) == []


def test_imports_only_go_down_the_layers():
    layer = {name: i for i, names in enumerate(LAYERS) for name in names}
    upward = sorted(f"{a} -> {b}" for a, targets in _top_graph(_graph()).items() for b in targets
                    if layer[b] >= layer[a])
    assert upward == []


def test_the_loop_imports_no_recording():
    """The simulation layer knows nothing of Rerun: the recording is an observer the runner attaches."""
    edges = sorted(f"{a} -> {b}" for a, targets in _graph().items() for b in targets
                   if _top(a) == "sim" and _top(b) == "viz")
    assert edges == []


def test_the_checks_can_fail():
    """The checks see a cycle and an upward edge where there is one."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    graph = {"nnmpc.robot.x": {"nnmpc.mpc.y"}, "nnmpc.mpc.y": {"nnmpc.robot.x"}}
    assert _top_graph(graph) == {"robot": {"mpc"}, "mpc": {"robot"}}


@pytest.mark.parametrize("source, expected", [
    ("from nnmpc.robot import arm", {"nnmpc.robot", "nnmpc.robot.arm"}),
    ("def f():\n    import nnmpc.mpc.costs", {"nnmpc.mpc.costs"}),
    ("from . import base", {"nnmpc.predictors", "nnmpc.predictors.base"}),
    ("if TYPE_CHECKING:\n    from nnmpc.sim import world", {"nnmpc.sim", "nnmpc.sim.world"}),
])
def test_imports_are_read_everywhere(tmp_path, monkeypatch, source, expected):
    """Relative, function-level and type-only imports all count."""
    fake = tmp_path / "nnmpc"
    (fake / "predictors").mkdir(parents=True)
    path = fake / "predictors" / "oracle.py"
    path.write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    assert _imports(path) == expected
