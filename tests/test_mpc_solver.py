"""Shooting solver, SLSQP baseline and oracle model (docs/model.md#nmpc, issue 4)."""

import math

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from nnmpc.geometry import link_obstacle_distances
from nnmpc.mpc.costs import CostContext, MPCCost, build_cost, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import (
    BFGS,
    LBFGS,
    SLSQP,
    Adam,
    ProjectedGaussNewton,
    ProjectedNewton,
    Solver,
    SquashedNewton,
)
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.predictors.oracle import OraclePredictor
from nnmpc.robot import Plant, build_robot

F64 = torch.float64
THETA0 = torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=F64)
SOLVERS = {"pgn": ProjectedGaussNewton, "pnewton": ProjectedNewton, "newton": SquashedNewton, "bfgs": BFGS,
           "lbfgs": LBFGS, "adam": Adam, "slsqp": SLSQP}
OPTIMIZERS = ["pgn", "pnewton", "newton", "bfgs", "lbfgs", "adam"]


def make(objective, name: str, **kw) -> Solver:
    """The solver ``name`` on ``objective`` with the paper arm's ±24 V."""
    return SOLVERS[name](objective, 24.0, **kw)


def paper(robot, clearance=True):
    return paper_cost(CostContext.of(robot, 0.5), clearance=clearance)


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def objective(robot):
    return MPCObjective(FirstOrderJointModel.paper_motors(), robot.kinematics, paper(robot), 5, 2)


def random_problems(robot, n, seed=0, n_p=5):
    """n feasible NMPC problems: random state and motion, a reachable target, a sphere that
    drifts near the arm (but clears the current configuration by 0.1 m) and cube A; plus a
    random warm start within ±24 V."""
    kin = robot.kinematics
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([1.5, 1.0, 1.5, 1.5], dtype=F64)
    th = (torch.rand(n, 4, generator=g, dtype=F64) * 2 - 1) * scale
    th_prev = th - (torch.rand(n, 4, generator=g, dtype=F64) * 2 - 1) * torch.tensor(
        [0.1, 0.1, 0.5, 0.5]
    )
    target = kin.ee_position(th + (torch.rand(n, 4, generator=g, dtype=F64) * 2 - 1) * 0.6)
    box_c = torch.tensor([[[0.30, -0.20, 0.20]]], dtype=F64)
    box_h = torch.full((1, 3), 0.07, dtype=F64)
    sph = torch.empty(n, 3, dtype=F64)
    seg = kin.capsule_segments(th)
    for b in range(n):
        while True:
            c = kin.ee_position(
                th[b : b + 1] + (torch.rand(1, 4, generator=g, dtype=F64) * 2 - 1) * 0.6
            )
            c = c + 0.05 * torch.randn(1, 3, generator=g, dtype=F64)
            d = link_obstacle_distances(
                seg[b : b + 1], kin.capsule_radii, c[:, None], torch.tensor([0.1])
            )
            if float(d.min()) > 0.1:
                sph[b] = c[0]
                break
    drift = 0.02 * torch.arange(1, n_p + 1, dtype=F64)[None, :, None, None]
    obs = Obstacles(sph[:, None, None] + drift, torch.tensor([0.1], dtype=F64), box_c, box_h)
    warm = (torch.rand(n, 2, 4, generator=g, dtype=F64) * 2 - 1) * 24
    return MPCProblem(th, th_prev, target[:, None].expand(n, n_p, 3), obs), warm


def free_space_problem(target=(0.5, 0.3, 0.4), n_p=5):
    return MPCProblem(
        THETA0.clone(), THETA0.clone(), torch.tensor(target, dtype=F64).expand(1, n_p, 3)
    )


# ----------------------------------------------------------------------------- behaviour
@pytest.mark.parametrize("optimizer", OPTIMIZERS)
def test_free_space_first_voltage_reduces_predicted_distance(robot, objective, optimizer):
    problem = free_space_problem()
    solver = make(objective, optimizer, max_iter=30)
    res = solver.solve(problem)
    kin, model = robot.kinematics, objective.model
    target = problem.desired[:, 0]
    now = (kin.ee_position(problem.theta) - target).norm()
    after = (
        kin.ee_position(model.step(problem.theta, problem.theta_prev, res.u)) - target
    ).norm()
    assert float(after) < float(now) - 1e-3
    zero = objective(problem, torch.zeros(1, 2, 4, dtype=F64))
    assert float(res.cost) < float(zero.total)
    d_p = (res.prediction.ee - res.prediction.desired).norm(dim=-1)[0]
    assert float(d_p[-1]) < float(now) - 0.01
    assert res.u.shape == (1, 4) and res.plan.shape == (1, 2, 4)
    assert torch.equal(res.u, res.plan[:, 0])
    assert res.iterations.shape == (1,) and res.evaluations >= 1 and res.solve_time > 0
    assert not bool(res.fallback.any())
    assert set(res.breakdown) == set(objective.cost.terms)


def test_shooting_costs_match_slsqp_on_10_random_problems(robot, objective):
    _compare_with_slsqp(robot, objective, 10, seed=1)


@pytest.mark.slow
def test_shooting_costs_match_slsqp_on_50_random_problems(robot, objective):
    _compare_with_slsqp(robot, objective, 50, seed=2)


def _compare_with_slsqp(robot, objective, n, seed):
    """Per problem: J_shooting ≤ 1.01 J_SLSQP, both from the same warm start (nonconvex problems:
    the shooting solver uses its batched multi-start, which is part of the method)."""
    problems, warm = random_problems(robot, n, seed)
    ref = make(objective, "slsqp", max_iter=200, ftol=1e-9).solve(problems, warm)
    for res in (make(objective, "pnewton", max_iter=30, multi_start=4, initial_step=2.0).solve(problems, warm),
                make(objective, "pgn", max_iter=30, multi_start=4).solve(problems, warm)):
        ratio = res.cost / ref.cost
        assert bool((ratio <= 1.01).all()), (
            f"{res.method}: worst ratio {float(ratio.max()):.4f} at {int(ratio.argmax())}"
        )
        assert not bool(res.fallback.any()) and not bool(ref.fallback.any())


def test_pgn_reaches_the_pnewton_optimum_on_random_problems(robot, objective):
    """Converged (enough iterations, the same starts), pgn and pnewton find the same optimum
    to 1e-8 on most problems (nonconvex: from the same starts a few land in other local optima,
    none more than 3 % apart)."""
    problems, warm = random_problems(robot, 12, seed=7)
    a = make(objective, "pnewton", max_iter=60, multi_start=4, tol=1e-12, gtol=1e-9).solve(problems, warm)
    b = make(objective, "pgn", max_iter=60, multi_start=4, tol=1e-12, gtol=1e-9).solve(problems, warm)
    rel = (b.cost - a.cost).abs() / a.cost
    assert float((rel <= 1e-8).double().mean()) >= 0.8 and float(rel.max()) <= 0.03, rel


@pytest.mark.parametrize("optimizer", ["pgn", "pnewton", "bfgs"])
def test_batch_solves_problems_independently(robot, objective, optimizer):
    problems, warm = random_problems(robot, 3, seed=4)
    solver = make(objective, optimizer, max_iter=8)
    batched = solver.solve(problems, warm)
    for b in range(3):
        single = solver.solve(problems.select(b), warm[b : b + 1])
        assert torch.allclose(batched.cost[b : b + 1], single.cost, rtol=1e-7)
        assert torch.allclose(batched.plan[b : b + 1], single.plan, atol=1e-5)
        assert int(batched.iterations[b]) == int(single.iterations[0])


def test_multi_start_never_worse_than_warm_start_alone(robot, objective):
    problems, warm = random_problems(robot, 4, seed=5)
    one = make(objective, "pnewton", max_iter=8).solve(problems, warm)
    many = make(objective, "pnewton", max_iter=8, multi_start=4).solve(problems, warm)
    assert bool((many.cost <= one.cost * (1 + 1e-9)).all())


def test_warm_start_is_the_shifted_previous_plan(robot, objective):
    problem = free_space_problem()
    first = make(objective, "pnewton", max_iter=20).solve(problem)
    zero_iter = make(objective, "pnewton", max_iter=0)
    again = zero_iter.solve(problem, first.plan)
    shifted = torch.cat([first.plan[:, 1:], first.plan[:, -1:]], 1)
    assert torch.allclose(again.plan, shifted)
    assert int(again.iterations[0]) == 0


# ----------------------------------------------------------------------------- robustness
class NaNModel(JointPredictionModel):
    """Returns NaN predictions where any voltage exceeds ``threshold`` (all, with threshold < 0)."""

    def __init__(self, threshold: float):
        super().__init__()
        self.inner = FirstOrderJointModel.paper_motors()
        self.threshold = threshold

    def step(self, theta, theta_prev, u, u_prev=None):
        return self.rollout(theta, theta_prev, u[:, None])[:, 0]

    def rollout(self, theta, theta_prev, inputs, u_prev=None):
        out = self.inner.rollout(theta, theta_prev, inputs)
        bad = (inputs.abs() > self.threshold).flatten(1).any(-1)
        return torch.where(bad[:, None, None], torch.full_like(out, float("nan")), out)


ADVERSARIAL = torch.tensor(
    [[[1e6, -1e9, float("nan"), float("inf")], [-float("inf"), 30.0, -24.0, float("nan")]]],
    dtype=F64,
)


def _check_safe(res, v_max=24.0):
    assert bool(torch.isfinite(res.plan).all()) and bool(torch.isfinite(res.u).all())
    assert float(res.plan.abs().max()) <= v_max


@pytest.mark.parametrize("optimizer", OPTIMIZERS + ["slsqp"])
def test_voltages_within_bounds_from_adversarial_starts(robot, objective, optimizer):
    problem = free_space_problem()
    solver = make(objective, optimizer, max_iter=20) if optimizer == "slsqp" else make(
        objective, optimizer, max_iter=10, multi_start=2)
    res = solver.solve(problem, ADVERSARIAL)
    _check_safe(res)
    assert not bool(res.fallback.any())
    # a model that fails beyond 20 V: the solver must still come back finite and bounded
    obj = MPCObjective(NaNModel(20.0), robot.kinematics, paper(robot), 5, 2)
    solver.objective = obj
    res = solver.solve(problem, ADVERSARIAL)
    _check_safe(res)
    assert bool(torch.isfinite(res.cost).all())


@pytest.mark.parametrize("optimizer", OPTIMIZERS + ["slsqp"])
def test_total_failure_falls_back_to_shifted_previous_plan(robot, optimizer):
    obj = MPCObjective(NaNModel(-1.0), robot.kinematics, paper(robot), 5, 2)
    solver = make(obj, optimizer, max_iter=5)
    res = solver.solve(free_space_problem(), ADVERSARIAL)
    _check_safe(res)
    assert bool(res.fallback.all()) and res.status == "fallback"
    expected = torch.tensor([[-24.0, 24.0, -24.0, 0.0]] * 2, dtype=F64)[None]  # shifted, sanitised
    assert torch.equal(res.plan, expected)
    assert not bool(res.converged.any())


def test_solver_rejects_bad_settings(objective):
    with pytest.raises(ValueError, match="radius_factors"):
        make(objective, "pnewton", radius_factors=[0.0, 1.0])
    with pytest.raises(ValueError, match="multi_start"):
        make(objective, "pnewton", multi_start=0)
    with pytest.raises(ValueError, match="squash"):
        make(objective, "bfgs", squash="cube")
    with pytest.raises(ValueError, match=r"u_max=\[-1\.0"):
        SLSQP(objective, -1.0)
    with pytest.raises(ValueError, match="4 finite bounds"):
        ProjectedNewton(objective, [24.0, 24.0])


# ----------------------------------------------------------------------------- oracle
def test_oracle_reproduces_the_plant_and_is_differentiable(robot):
    plant = Plant(robot, 0.5, 10, batch_size=2)
    g = torch.Generator().manual_seed(0)
    plant.reset(
        THETA0 + 0.1 * torch.randn(2, 4, generator=g, dtype=F64),
        0.2 * torch.randn(2, 4, generator=g, dtype=F64),
    )
    plant.set_link_mass(4, 1.0, instances=[1])
    volts = (torch.rand(2, 3, 4, generator=g, dtype=F64) * 2 - 1) * 24
    oracle = OraclePredictor(robot, 0.5, substeps=10, plant=plant)
    pred = oracle.rollout(plant.theta.clone(), plant.theta.clone(), volts)
    true = torch.stack([plant.step(volts[:, j]) for j in range(3)], 1)
    assert torch.allclose(pred, true, atol=1e-10)
    coarse = OraclePredictor(robot, 0.5, substeps=2)
    coarse.observe(plant.theta_dot, plant.link_masses, plant.motor_gain)
    th = plant.theta.clone()
    nxt = coarse.step(th, th, volts[:, 0])
    plant_copy = Plant(robot, 0.5, 10, batch_size=2)
    plant_copy.reset(th, plant.theta_dot)
    plant_copy.link_masses = plant.link_masses.clone()
    assert torch.allclose(nxt, plant_copy.step(volts[:, 0]), atol=1e-3)
    # multi-start batches repeat each observed row
    assert coarse.rollout(
        th.repeat_interleave(3, 0), th.repeat_interleave(3, 0), volts[:, :1].repeat_interleave(3, 0)
    ).shape == (6, 1, 4)
    fast = OraclePredictor(robot, 0.5, substeps=1)
    fast.observe(plant.theta_dot[:1])
    v = (volts[:1, :2] * 0.5).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda u: fast.rollout(th[:1], th[:1], u), (v,), eps=1e-6, atol=1e-6
    )


def _reach(robot, offset, steps, tol=0.02):
    """Closed loop with the oracle model from rest towards the EE point at θ0 + offset."""
    plant = Plant(robot, 0.5, 10)
    oracle = OraclePredictor(robot, 0.5, substeps=1, plant=plant)
    kin = robot.kinematics
    target = kin.ee_position(THETA0 + torch.tensor([offset], dtype=F64))
    obj = MPCObjective(oracle, kin, paper(robot), 3, 1)
    solver = make(obj, "pnewton", max_iter=6)
    theta = plant.reset()
    prev, plan, errors = theta.clone(), None, []
    for _ in range(steps):
        res = solver.solve(MPCProblem(theta, prev, target[:, None].expand(1, 3, 3)), plan)
        _check_safe(res)
        plan, prev = res.plan, theta
        theta = plant.step(res.u)
        errors.append(float((kin.ee_position(theta) - target).norm()))
        if errors[-1] < tol:
            break
    return errors


def test_closed_loop_with_oracle_reaches_nearby_target(robot):
    errors = _reach(robot, [0.1, 0.0, 0.25, -0.3], steps=12)
    assert errors[-1] < 0.02 and errors[0] > 0.02


@pytest.mark.slow
def test_closed_loop_with_oracle_reaches_s0_target(robot):
    """S0 (docs/model.md#s0): the static target (0.5, 0.3, 0.4) from θ(0), within 2 cm in 20 s."""
    plant = Plant(robot, 0.5, 10)
    oracle = OraclePredictor(robot, 0.5, substeps=1, plant=plant)
    kin = robot.kinematics
    target = torch.tensor([[0.5, 0.3, 0.4]], dtype=F64)
    solver = make(MPCObjective(oracle, kin, paper(robot), 5, 2), "pnewton", max_iter=8)
    theta = plant.reset()
    prev, plan = theta.clone(), None
    for _ in range(40):
        res = solver.solve(MPCProblem(theta, prev, target[:, None].expand(1, 5, 3)), plan)
        plan, prev = res.plan, theta
        theta = plant.step(res.u)
    assert float((kin.ee_position(theta) - target).norm()) < 0.02


# ----------------------------------------------------------------------------- configs
@pytest.mark.parametrize("name", sorted(SOLVERS))
def test_solver_configs_instantiate(objective, name):
    cfg = OmegaConf.load(f"conf/solver/{name}.yaml")
    solver = instantiate(cfg)(objective, u_max=torch.full((4,), 24.0, dtype=F64))
    assert type(solver) is SOLVERS[name]
    res = solver.solve(free_space_problem())
    _check_safe(res)
    assert res.method == name


def test_cost_config_instantiates_every_term_bound_to_the_robot(robot):
    cfg = OmegaConf.load("conf/cost/paper.yaml")
    cost = build_cost(cfg, CostContext.of(robot, 0.5))
    assert isinstance(cost, MPCCost) and "clearance" in cost.terms
    cfg.terms.clearance = None
    pure = build_cost(cfg, CostContext.of(robot, 0.5))
    assert "clearance" not in pure.terms
    assert math.isclose(cost.terms["tracking"].weight, 10.0)
    assert math.isclose(cost.terms["obstacle"].weight, 0.9)
    lim = cost.terms["joint_limits"]
    assert torch.allclose(lim.upper, torch.full((4,), math.radians(170.0), dtype=F64))
    assert torch.allclose(cost.terms["joint_velocity"].limit, torch.full((4,), math.radians(400.0), dtype=F64))
    cfg.terms.tracking.weight = -1.0
    with pytest.raises(ValueError, match=r"cost.terms.tracking: weight=-1.0 is invalid"):
        build_cost(cfg, CostContext.of(robot, 0.5))


@pytest.mark.parametrize(("optimizer", "block_rows"), [("pgn", None), ("pgn", 8), ("pnewton", None), ("bfgs", None)])
def test_per_instance_models_batched_equals_looped(robot, optimizer, block_rows, monkeypatch):
    """B robots, each with its own adapted output layers: one batched solve = B single solves,
    also when the batch is larger than pgn's evaluation blocks (``block_rows``: a campaign)."""
    if block_rows is not None:
        from nnmpc.mpc.solvers import ProjectedGaussNewton

        monkeypatch.setattr(ProjectedGaussNewton, "BLOCK_ROWS", block_rows)
        monkeypatch.setattr(ProjectedGaussNewton, "JET_ROWS", block_rows)
    from nnmpc.predictors.checkpoint import load_default_predictor

    base = load_default_predictor(dtype=F64, robot=robot, sample_time=0.5)
    multi = base.expand(3)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        multi.w_out.add_(0.05 * torch.randn(multi.w_out.shape, generator=g, dtype=F64))
    problems, warm = random_problems(robot, 3, seed=1)
    problems.u_prev = torch.zeros(3, 4, dtype=F64)
    cost = paper(robot)
    batched = make(MPCObjective(multi, robot.kinematics, cost, 5, 2), optimizer)
    res = batched.solve(problems, warm)
    for b in range(3):
        single = base.expand(1)
        with torch.no_grad():
            single.w_out.copy_(multi.w_out[b : b + 1])
        alone = make(MPCObjective(single, robot.kinematics, cost, 5, 2), optimizer)
        r1 = alone.solve(problems.select(b), warm[b : b + 1])
        assert torch.allclose(res.plan[b], r1.plan[0], atol=1e-9)
        assert abs(float(res.cost[b]) - float(r1.cost)) < 1e-9


def test_pgn_candidate_values_only_takes_the_same_steps(robot, objective):
    """Derivatives at every candidate or only at the accepted points (large batches): the same
    iterates (the candidates, the ratio test and the curvature at each accepted point agree)."""
    problems, warm = random_problems(robot, 5, seed=8)
    a = make(objective, "pgn", candidate_derivatives=True).solve(problems, warm)
    b = make(objective, "pgn", candidate_derivatives=False).solve(problems, warm)
    assert torch.allclose(a.plan, b.plan, atol=1e-9) and torch.allclose(a.cost, b.cost, rtol=1e-10)
    assert torch.equal(a.iterations, b.iterations) and b.evaluations > a.evaluations - 1


def test_pgn_quality_check_iterates_on_only_where_the_decrement_is_still_large(robot, objective):
    """After max_iter, only problems still far from converged go on (up to extra_iter more)."""
    from nnmpc.mpc.solvers import ProjectedGaussNewton

    problems, warm = random_problems(robot, 6, seed=7)
    rt = ProjectedGaussNewton(objective, 24.0, max_iter=1, extra_iter=0).solve(problems, warm)
    checked = ProjectedGaussNewton(objective, 24.0, max_iter=1, extra_iter=6, extra_tol=1e-3).solve(problems, warm)
    converged = ProjectedGaussNewton(objective, 24.0, max_iter=7, extra_iter=0).solve(problems, warm)
    assert bool((checked.cost <= rt.cost * (1 + 1e-12)).all())
    more = checked.iterations > rt.iterations
    assert bool(more.any()), "no problem needed the extra iterations: the check never fired"
    assert int(checked.iterations.sum()) < int(converged.iterations.sum())
    assert bool((checked.cost <= converged.cost * (1 + 1e-3) + 1e-9).all())
    with pytest.raises(ValueError, match="solver.extra_iter"):
        ProjectedGaussNewton(objective, 24.0, extra_iter=-1)
