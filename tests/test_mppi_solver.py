"""The MPPI sampling solver (``solver=mppi``, issue 23): descent, bounds, batching, options, the extra."""

from __future__ import annotations

import sys

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from nnmpc.errors import UserError
from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import MPPI
from nnmpc.mpc.solvers.mppi import ENGINES, MissingExtraError
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.robot import build_robot

F64 = torch.float64
U_MAX = 24.0
#: a batched solve against the same problems one by one: the objective's batched products agree
#: with the single-row ones to round-off (1e-15 relative per op here), which the softmax weights
#: (exp of cost differences over λ = 1e-2) amplify by at most ~|ΔJ|/λ ≈ 1e3; 1e-9 leaves margin
BATCH_RTOL = 1e-9


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def objective(robot):
    """The paper arm with a first-order motor model (fast), N_P = 5, N_C = 2, cost [4] + penalties."""
    return MPCObjective(FirstOrderJointModel.paper_motors(), robot.kinematics,
                        paper_cost(CostContext.of(robot, 0.5)), 5, 2)


def problems(robot, n: int, seed: int = 0) -> tuple[MPCProblem, torch.Tensor]:
    """n problems: random postures, a reachable target 0.3 rad of posture away, a sphere and a box,
    and a random warm start within ±U_MAX (B, 2, 4)."""
    g = torch.Generator().manual_seed(seed)
    theta = (2 * torch.rand(n, 4, generator=g, dtype=F64) - 1) * torch.tensor([1.5, 1.0, 1.5, 1.5], dtype=F64)
    prev = theta - 0.05 * (2 * torch.rand(n, 4, generator=g, dtype=F64) - 1)
    target = robot.kinematics.ee_position(theta + 0.3 * (2 * torch.rand(n, 4, generator=g, dtype=F64) - 1))
    obs = Obstacles(torch.tensor([[[0.6, 0.6, 0.6]]], dtype=F64).expand(n, 5, 1, 3), torch.tensor([0.1], dtype=F64),
                    torch.tensor([[[0.30, -0.20, 0.20]]], dtype=F64), torch.full((1, 3), 0.07, dtype=F64))
    warm = U_MAX * (2 * torch.rand(n, 2, 4, generator=g, dtype=F64) - 1)
    return MPCProblem(theta, prev, target[:, None].expand(n, 5, 3), obs), warm


def solver(objective, engine: str, **kw) -> MPPI:
    opts = {"samples": 64, "iterations": 3, "temperature": 1e-2, "noise": 0.2, **kw}
    return MPPI(objective, U_MAX, engine=engine, **opts)


@pytest.mark.parametrize("engine", ENGINES)
def test_solve_lowers_the_cost_of_the_warm_start_and_keeps_the_bounds(robot, objective, engine):
    problem, warm = problems(robot, 6)
    s = solver(objective, engine)
    before = s.evaluate(problem, warm).total
    res = s.solve(problem, warm)
    # never worse than the warm start (it is one of the plans evaluated), and clearly better on
    # these random starts: a warm start at random inputs is far from optimal
    assert bool((res.cost <= before).all())
    assert float((res.cost / before).median()) < 0.7
    assert bool((res.plan.abs() <= U_MAX).all()) and bool(torch.isfinite(res.plan).all())
    assert not bool(res.fallback.any()) and res.method == "mppi"
    torch.testing.assert_close(res.cost, s.evaluate(problem, res.plan).total, rtol=1e-12, atol=0)


@pytest.mark.parametrize("engine", ENGINES)
def test_noise_at_the_bounds_is_clipped_onto_them(robot, objective, engine):
    """Warm starts on the bounds and a large σ: every sample leaves the box unless clipped."""
    problem, _ = problems(robot, 3, seed=1)
    warm = torch.full((3, 2, 4), U_MAX, dtype=F64)
    res = solver(objective, engine, noise=3.0).solve(problem, warm)
    assert bool((res.plan.abs() <= U_MAX).all()) and not bool(res.fallback.any())


@pytest.mark.parametrize("engine", ENGINES)
def test_batched_equals_looped(robot, objective, engine):
    """Each row's noise does not depend on the other rows: B problems in one call solve like B calls."""
    problem, warm = problems(robot, 5, seed=2)
    s = solver(objective, engine)
    batched = s.solve(problem, warm)
    for b in range(5):
        one = s.solve(problem.select(slice(b, b + 1)), warm[b : b + 1])
        torch.testing.assert_close(one.plan, batched.plan[b : b + 1], rtol=BATCH_RTOL, atol=BATCH_RTOL * U_MAX)
        torch.testing.assert_close(one.cost, batched.cost[b : b + 1], rtol=BATCH_RTOL, atol=0)


def test_seeded_and_leaves_the_global_rng_alone(robot, objective):
    problem, warm = problems(robot, 2, seed=3)
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    first = solver(objective, "pytorch_mppi").solve(problem, warm)
    assert torch.equal(torch.rand(3), expected)  # the package's draws are under a forked RNG
    again = solver(objective, "pytorch_mppi").solve(problem, warm)
    assert torch.equal(first.plan, again.plan)
    other = solver(objective, "pytorch_mppi", seed=1).solve(problem, warm)
    assert not torch.equal(first.plan, other.plan)


def test_more_iterations_reach_lower_costs(robot, objective):
    """A property of the update: from the same warm start, 12 iterations end no higher than 1
    (the best plan evaluated is kept, and the first iteration's draws are the same)."""
    problem, warm = problems(robot, 4, seed=4)
    one = solver(objective, "torch", iterations=1).solve(problem, warm).cost
    many = solver(objective, "torch", iterations=12, noise_decay=0.8).solve(problem, warm).cost
    assert bool((many <= one).all()) and float((many / one).median()) < 0.99


@pytest.mark.parametrize(("option", "value", "key"), [
    ("samples", 0, "solver.samples"), ("samples", 2.5, "solver.samples"), ("iterations", 0, "solver.iterations"),
    ("temperature", 0.0, "solver.temperature"), ("temperature", -1.0, "solver.temperature"),
    ("temperature", float("inf"), "solver.temperature"), ("noise", 0.0, "solver.noise"),
    ("noise", float("nan"), "solver.noise"), ("noise_decay", 0.0, "solver.noise_decay"),
    ("noise_decay", 1.5, "solver.noise_decay"), ("engine", "cem", "solver.engine"),
    ("multi_start", 0, "solver.multi_start")])
def test_bad_options_name_their_key(objective, option, value, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        MPPI(objective, U_MAX, **{option: value})


def test_config_instantiates(objective):
    cfg = OmegaConf.load("conf/solver/mppi.yaml")
    s = instantiate(cfg)(objective, u_max=torch.full((4,), U_MAX, dtype=F64))
    assert type(s) is MPPI and s.engine == "torch"


def test_missing_extra_is_a_user_error_with_the_install_line(objective, monkeypatch):
    monkeypatch.setitem(sys.modules, "pytorch_mppi", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'nnmpc\[mppi\]'") as info:
        MPPI(objective, U_MAX, engine="pytorch_mppi")
    assert isinstance(info.value, UserError)
    MPPI(objective, U_MAX)  # the default engine, written here, needs no extra


def test_runner_exits_2_with_the_install_line_without_the_extra(tmp_path, monkeypatch, capsys):
    from nnmpc import runner

    monkeypatch.setitem(sys.modules, "pytorch_mppi", None)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setattr(sys, "argv", ["nnmpc-run", "solver=mppi", "solver.engine=pytorch_mppi", "scenario.duration=1.0",
                                      "progress=false", "logger.enabled=false", f"run_dir={tmp_path / 'run'}"])
    with pytest.raises(SystemExit) as info:
        runner.main()
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "pip install 'nnmpc[mppi]'" in err and "Traceback" not in err, err
    assert not (tmp_path / "run").exists()
