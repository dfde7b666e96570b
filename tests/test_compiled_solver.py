"""The compiled projected Newton (``solver=pnewton_compiled``, :mod:`nnmpc.mpc.solvers.compiled`).

Same algorithm as the eager ``pnewton`` with a different evaluation schedule, so it must reach
the same plans (up to rounding) and stay within ±V_max from any start.
Compiling needs a C++ compiler; without one the tests are skipped with that reason."""

import shutil

import pytest
import torch
from test_mpc_solver import F64, objective, random_problems, robot  # noqa: F401  (fixtures)

from nnmpc.mpc.solvers import CompiledProjectedNewton, ProjectedNewton

pytestmark = pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("c++") is None,
    reason="torch.compile (inductor, CPU) needs a C++ compiler",
)


@pytest.fixture(scope="module")
def solvers(objective):  # noqa: F811
    return ProjectedNewton(objective, 24.0), CompiledProjectedNewton(objective, 24.0)


def test_compiled_matches_eager_pnewton(robot, solvers):  # noqa: F811
    eager, compiled = solvers
    problems, warm = random_problems(robot, 4, seed=3)
    for b in range(4):
        p, w = problems.select(b), warm[b : b + 1]
        r_e, r_c = eager.solve(p, w), compiled.solve(p, w)
        assert r_c.method == "pnewton_compiled"
        assert torch.isfinite(r_c.plan).all() and r_c.plan.abs().max() <= 24.0
        # the same trust-region iterates; the schedule of evaluations differs, not the maths
        assert abs(float(r_c.cost) - float(r_e.cost)) <= 1e-6 * (1 + abs(float(r_e.cost)))
        assert int(r_c.iterations) == int(r_e.iterations)


def test_compiled_bounds_from_adversarial_starts(robot, solvers):  # noqa: F811
    _, compiled = solvers
    problems, _ = random_problems(robot, 1, seed=5)
    for warm in (torch.full((1, 2, 4), 1e9, dtype=F64), torch.full((1, 2, 4), float("nan"), dtype=F64)):
        res = compiled.solve(problems, warm)
        assert torch.isfinite(res.u).all() and res.u.abs().max() <= 24.0
        assert torch.isfinite(res.cost).all()



@pytest.mark.slow  # one cold compile of the iteration graph: 1-2 min on a 2-core machine
def test_compiled_pgn_matches_eager_pgn(robot, objective):  # noqa: F811
    """pgn_compiled = pgn: the same iterates (one graph for the first evaluation and every
    iteration), within ±V_max from adversarial starts, and no recompilation per problem."""
    import torch._dynamo

    from nnmpc.mpc.solvers import CompiledProjectedGaussNewton, ProjectedGaussNewton

    eager, compiled = ProjectedGaussNewton(objective, 24.0), CompiledProjectedGaussNewton(objective, 24.0)
    problems, warm = random_problems(robot, 4, seed=3)
    torch._dynamo.reset()
    for b in range(4):
        p, w = problems.select(b), warm[b : b + 1]
        r_e, r_c = eager.solve(p, w), compiled.solve(p, w)
        assert r_c.method == "pgn_compiled"
        assert abs(float(r_c.cost) - float(r_e.cost)) <= 1e-9 * (1 + abs(float(r_e.cost)))
        assert int(r_c.iterations) == int(r_e.iterations)
    res = compiled.solve(problems.select(0), torch.full((1, 2, 4), float("nan"), dtype=F64))
    assert torch.isfinite(res.u).all() and res.u.abs().max() <= 24.0
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] <= 2
