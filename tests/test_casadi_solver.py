"""CasADi baseline (issue 15): the same problem as nnmpc's objective, solved by IPOPT and SQP."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from nnmpc.geometry import capsule_sphere_distance, segment_box_sdf
from nnmpc.mpc.costs import (
    ClearancePenalty,
    CostContext,
    JointLimitPenalty,
    JointVelocityPenalty,
    MPCCost,
    ObstacleCost,
    TrackingCost,
    paper_cost,
)
from nnmpc.mpc.objective import MPCObjective, shift_plan
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import ProjectedNewton
from nnmpc.predictors.checkpoint import load_default_predictor
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.robot import Plant, build_robot
from nnmpc.scenarios.trajectories import CUBE_A, PAPER_SPHERE_RADIUS, paper_sphere_center, rectangle_path

ca = pytest.importorskip("casadi")

from nnmpc.mpc.solvers.casadi_nlp import (  # noqa: E402  (needs casadi)
    CasadiSolver,
    capsule_sphere_expr,
    segment_box_expr,
)

F64 = torch.float64
T = 0.5
CONF = "conf/solver/casadi.yaml"


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def cost(robot):
    return paper_cost(CostContext.of(robot, T))


@pytest.fixture(scope="module")
def learned(robot):
    return load_default_predictor(dtype=F64, robot=robot, sample_time=T)


def _obstacles(b: int, n_p: int, g: torch.Generator, spheres: int = 2, boxes: int = 2) -> Obstacles:
    """Spheres drifting around the arm's workspace and two boxes (cube A and cube C of docs/model.md#scenarios),
    so that some random plans penetrate them."""
    if not spheres and not boxes:
        return Obstacles()
    centre = torch.tensor([0.35, 0.0, 0.25], dtype=F64)
    sph = centre + 0.25 * torch.randn(b, n_p, spheres, 3, generator=g, dtype=F64) if spheres else None
    radii = torch.tensor([0.1, 0.05][:spheres], dtype=F64) if spheres else None
    box_c = torch.tensor([[[0.30, -0.20, 0.20], [0.0, 0.0, 0.40]]], dtype=F64)[:, :boxes] if boxes else None
    box_h = torch.tensor([[0.07] * 3, [0.1, 0.1, 0.1]], dtype=F64)[:boxes] if boxes else None
    return Obstacles(sph, radii, box_c, box_h)


def _random_problem(robot, b: int, n_p: int, g: torch.Generator, **obstacles) -> MPCProblem:
    th = torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=F64) + 0.4 * torch.randn(b, 4, generator=g, dtype=F64)
    th_prev = th - 0.05 * torch.randn(b, 4, generator=g, dtype=F64)
    desired = robot.kinematics.ee_position(th)[:, None] + 0.1 * torch.randn(b, n_p, 3, generator=g, dtype=F64)
    u_prev = 24 * (2 * torch.rand(b, 4, generator=g, dtype=F64) - 1)
    return MPCProblem(th, th_prev, desired, _obstacles(b, n_p, g, **obstacles), u_prev)


# ----------------------------------------------------------------------------- geometry
def test_distance_expressions_equal_geometry_module():
    """Capsule–sphere and capsule–box expressions against nnmpc.geometry, values and gradients,
    including axis-parallel, zero-length, face-touching and penetrating segments."""
    g = torch.Generator().manual_seed(1)
    n = 3000
    a = 0.3 * torch.randn(n, 3, generator=g, dtype=F64)
    b = a + 0.3 * torch.randn(n, 3, generator=g, dtype=F64)
    b[:300, 1:] = a[:300, 1:]  # parallel to x
    b[300:400] = a[300:400]  # a point
    a[400:800] *= 0.1  # near or inside the box
    b[400:800] *= 0.1
    h = 0.05 + 0.15 * torch.rand(n, 3, generator=g, dtype=F64)
    a[800:900, 0] = h[800:900, 0]  # in a face plane
    b[800:900, 0] = h[800:900, 0]
    c = 0.02 * torch.randn(n, 3, generator=g, dtype=F64)
    sa, sb, sc, sh = (ca.SX.sym(k, 3) for k in "abch")
    args = [[s[i] for i in range(3)] for s in (sa, sb, sc, sh)]
    box = segment_box_expr(ca, *args)
    sph = capsule_sphere_expr(ca, args[0], args[1], args[2], 0.1)
    ends = ca.vertcat(sa, sb)
    fn = ca.Function("d", [sa, sb, sc, sh], [box, ca.gradient(box, ends), sph, ca.gradient(sph, ends)]).map(n)
    vb, gb, vs, gs = (np.asarray(v) for v in fn(*(x.T.numpy() for x in (a, b, c, h))))
    seg = torch.stack([a, b], 1).requires_grad_(True)
    tb = segment_box_sdf(seg, c, h)
    (tgb,) = torch.autograd.grad(tb.sum(), seg)
    ts = capsule_sphere_distance(seg, 0.0, c, 0.1)
    (tgs,) = torch.autograd.grad(ts.sum(), seg)
    assert int((tb < 0).sum()) > 200  # the penetrating case is exercised
    np.testing.assert_allclose(vb.ravel(), tb.detach().numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(vs.ravel(), ts.detach().numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(gb.T, tgb.reshape(n, 6).numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(gs.T, tgs.reshape(n, 6).numpy(), rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- objective
CASES = {
    "no obstacles": dict(spheres=0, boxes=0),
    "spheres": dict(spheres=2, boxes=0),
    "boxes": dict(spheres=0, boxes=2),
    "spheres and boxes, offsets": dict(spheres=2, boxes=2),
}


@pytest.mark.parametrize("case", list(CASES))
def test_objective_equals_mpc_objective(robot, learned, cost, case):
    """J and every term at random plans (inside and outside the obstacles) to 1e-9, and dJ/du."""
    g = torch.Generator().manual_seed(list(CASES).index(case))
    n_p, n_c, b = 5, 2, 6
    model = learned.expand(b)  # per-instance output layers, each perturbed differently
    with torch.no_grad():
        model.w_out.add_(0.01 * torch.randn(model.w_out.shape, generator=g, dtype=F64))
    offsets = {}
    if case.endswith("offsets"):
        offsets = {"input_offset": 2.0 * torch.randn(b, 4, generator=g, dtype=F64),
                   "output_offset": (0.01 * torch.randn(1, 4, generator=g, dtype=F64)).expand(b, -1)}
    objective = MPCObjective(model, robot.kinematics, cost, n_p, n_c)
    solver = CasadiSolver(objective, 24.0)
    problem = dataclasses.replace(_random_problem(robot, b, n_p, g, **CASES[case]), **offsets)
    plan = 24 * (2 * torch.rand(b, n_c, 4, generator=g, dtype=F64) - 1)
    total, terms = solver.casadi_objective(problem, plan)
    with torch.no_grad():
        ref = objective(problem, plan)
    torch.testing.assert_close(total, ref.total, rtol=1e-12, atol=1e-9)
    assert set(terms) == set(ref.terms)
    for name in terms:
        torch.testing.assert_close(terms[name], ref.terms[name], rtol=1e-12, atol=1e-9)
    if CASES[case]["spheres"] or CASES[case]["boxes"]:
        assert float(ref.terms["clearance"].sum()) > 0  # some plans violate the clearance
    x = plan.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(objective(problem, x).total.sum(), x)
    torch.testing.assert_close(solver.casadi_gradient(problem, plan), grad, rtol=1e-9, atol=1e-9)


def test_objective_paper_inputs_angle_target_exact_min(robot):
    """The paper's 9 inputs, the angle target, ε = 0 and the exact minimum D_O (τ = 0)."""
    g = torch.Generator().manual_seed(3)
    model = JointMLPPredictor(target="angle", inputs="paper", generator=g, dtype=F64).freeze_hidden()
    with torch.no_grad():
        model.in_scale.uniform_(0.5, 2.0, generator=g)
        model.in_offset.normal_(0.0, 0.1, generator=g)
    terms = {"tracking": TrackingCost(epsilon=0.0), "obstacle": ObstacleCost(smoothing=0.0),
             "joint_velocity": JointVelocityPenalty(limit_deg=10.0),
             "joint_limits": JointLimitPenalty(lower=torch.full((4,), -0.3), upper=torch.full((4,), 0.4)),
             "clearance": ClearancePenalty(d_safe=0.2)}
    cost = MPCCost(terms).bind(CostContext.of(robot, T))
    objective = MPCObjective(model, robot.kinematics, cost, 4, 3)
    problem = _random_problem(robot, 5, 4, g)
    problem.u_prev = None
    plan = 24 * (2 * torch.rand(5, 3, 4, generator=g, dtype=F64) - 1)
    total, terms = CasadiSolver(objective, 24.0).casadi_objective(problem, plan)
    with torch.no_grad():
        ref = objective(problem, plan)
    torch.testing.assert_close(total, ref.total, rtol=1e-12, atol=1e-9)
    for name in ("joint_velocity", "joint_limits", "clearance"):  # every penalty is active somewhere
        assert float(ref.terms[name].sum()) > 0
        torch.testing.assert_close(terms[name], ref.terms[name], rtol=1e-12, atol=1e-9)


def test_objective_equals_on_a_panda_with_capsules_per_link():
    """Another arm: the Panda's 7 joints, 12 capsules (several on some links), its own limits and
    per-joint torque bounds, a random 7-joint MLP; J, terms and dJ/du at random plans."""
    robot = build_robot("panda")
    kin = robot.kinematics
    assert len(set(kin.capsule_links.tolist())) < kin.capsule_radii.shape[0]  # several per link
    g = torch.Generator().manual_seed(7)
    n = kin.n_joints
    model = JointMLPPredictor(n_joints=n, hidden=6, inputs="paper+prev_voltage", generator=g, dtype=F64)
    model.freeze_hidden()
    objective = MPCObjective(model, kin, paper_cost(CostContext.of(robot, T)), 3, 2)
    solver = CasadiSolver(objective, robot.u_max)
    b = 4
    th = 0.5 * torch.randn(b, n, generator=g, dtype=F64)
    problem = MPCProblem(th, th - 0.05 * torch.randn(b, n, generator=g, dtype=F64),
                         kin.ee_position(th)[:, None] + 0.1 * torch.randn(b, 3, 3, generator=g, dtype=F64),
                         _obstacles(b, 3, g, spheres=1, boxes=1), torch.randn(b, n, generator=g, dtype=F64))
    plan = robot.u_max * (2 * torch.rand(b, 2, n, generator=g, dtype=F64) - 1)
    total, terms = solver.casadi_objective(problem, plan)
    with torch.no_grad():
        ref = objective(problem, plan)
    assert ref.prediction.distances.shape[2] == kin.capsule_radii.shape[0]
    torch.testing.assert_close(total, ref.total, rtol=1e-12, atol=1e-9)
    for name in terms:
        torch.testing.assert_close(terms[name], ref.terms[name], rtol=1e-12, atol=1e-9)
    x = plan.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(objective(problem, x).total.sum(), x)
    torch.testing.assert_close(solver.casadi_gradient(problem, plan), grad, rtol=1e-9, atol=1e-9)


def test_adapted_weights_and_offsets_need_no_rebuild(robot, learned, cost):
    """Changing w_out and the offsets (online adaptation) changes J without a new build."""
    model = learned.expand(1)
    objective = MPCObjective(model, robot.kinematics, cost, 5, 2)
    solver = CasadiSolver(objective, 24.0)
    g = torch.Generator().manual_seed(5)
    problem = _random_problem(robot, 1, 5, g, spheres=1, boxes=0)
    plan = torch.zeros(1, 2, 4, dtype=F64)
    before, _ = solver.casadi_objective(problem, plan)
    with torch.no_grad():
        model.w_out.mul_(1.05)
    problem = dataclasses.replace(problem, input_offset=torch.full((1, 4), 3.0, dtype=F64))
    after, _ = solver.casadi_objective(problem, plan)
    with torch.no_grad():
        torch.testing.assert_close(after, objective(problem, plan).total, rtol=1e-12, atol=1e-9)
    assert abs(float(after - before)) > 1e-3
    assert solver.builds == 1


# ----------------------------------------------------------------------------- solving
def s2_problem(theta, theta_prev, t: float, u_prev, n_p: int = 5) -> MPCProblem:
    """Scenario S2 at time t (docs/model.md#scenarios): the rectangle path, cube A and the moving sphere."""
    tj = t + T * torch.arange(1, n_p + 1, dtype=F64)
    obs = Obstacles(paper_sphere_center(tj)[None, :, None], torch.tensor([PAPER_SPHERE_RADIUS], dtype=F64),
                    torch.tensor([CUBE_A.center], dtype=F64)[None], torch.tensor([CUBE_A.half_extents], dtype=F64))
    return MPCProblem(theta, theta_prev, rectangle_path(tj)[None], obs, u_prev)


@pytest.fixture(scope="module")
def s2_loop(robot, learned, cost):
    """20 problems along a short S2 closed loop (learned model, shooting solver, t = 8 … 17.5 s,
    through the hold's end and the start of the path), each with the loop's warm start and the
    shooting solver's cost."""
    plant = Plant(robot, T, 10)
    objective = MPCObjective(learned, robot.kinematics, cost, 5, 2)
    shooting = ProjectedNewton(objective, 24.0)
    theta = plant.reset()
    prev, plan, u_prev = theta.clone(), None, torch.zeros(1, 4, dtype=F64)
    rows = []
    for k in range(36):
        problem = s2_problem(theta, prev, k * T, u_prev)
        res = shooting.solve(problem, plan)
        if k >= 16:
            rows.append((problem, plan, float(res.cost)))
        plan, prev, u_prev = res.plan, theta, res.u
        theta = plant.step(res.u)
    return objective, rows


@pytest.mark.parametrize("method", ["ipopt", "sqpmethod"])
def test_solutions_within_one_percent_of_shooting(s2_loop, method):
    objective, rows = s2_loop
    solver = instantiate(OmegaConf.load(CONF), method=method)(objective, u_max=24.0)
    ratios = []
    for problem, warm, ref in rows:
        res = solver.solve(problem, warm)
        assert not bool(res.fallback.any())
        assert float(res.plan.abs().max()) <= 24.0
        ratios.append(float(res.cost) / ref)
    assert len(ratios) == 20
    assert max(ratios) <= 1.01, ratios
    assert solver.builds == 1 and solver.build_time > 0


def test_warm_start_multipliers_and_result_contract(s2_loop):
    """A solve from this solver's own last plan reuses its shifted multipliers and stays optimal;
    the result has the SolveResult contract (u_0 = plan[:, 0], cost = the objective at plan)."""
    objective, rows = s2_loop
    solver = CasadiSolver(objective, 24.0)
    problem, warm, _ = rows[0]
    first = solver.solve(problem, warm)
    assert solver.warm_multipliers(first.plan, 1).any()
    assert not solver.warm_multipliers(shift_plan(first.plan), 1).any()  # not its plan: cold
    torch.testing.assert_close(first.u, first.plan[:, 0])
    with torch.no_grad():
        torch.testing.assert_close(first.cost, objective(problem, first.plan).total)
    again = solver.solve(problem, first.plan)
    assert float(again.cost) <= float(first.cost) * 1.001 + 1e-9
    assert first.method == "casadi-ipopt" and first.iterations.shape == (1,)


def test_per_joint_bounds(s2_loop):
    objective, rows = s2_loop
    u_max = torch.tensor([24.0, 24.0, 3.0, 3.0], dtype=F64)
    problem, warm, _ = rows[3]
    res = CasadiSolver(objective, u_max).solve(problem, warm)
    assert bool((res.plan.abs() <= u_max + 1e-12).all()) and not bool(res.fallback.any())


def test_non_finite_problem_falls_back(s2_loop):
    objective, rows = s2_loop
    problem, warm, _ = rows[0]
    bad = MPCProblem(problem.theta, problem.theta_prev, torch.full_like(problem.desired, math.nan),
                     problem.obstacles, problem.u_prev)
    res = CasadiSolver(objective, 24.0).solve(bad, warm)
    assert bool(res.fallback.all()) and res.status == "fallback"
    torch.testing.assert_close(res.plan, shift_plan(warm))


def test_bad_configuration_names_the_key(robot, learned, cost):
    objective = MPCObjective(learned, robot.kinematics, cost, 5, 2)
    with pytest.raises(ValueError, match="solver.method"):
        CasadiSolver(objective, 24.0, method="snopt")
    with pytest.raises(ValueError, match="solver.u_max"):
        CasadiSolver(objective, torch.tensor([24.0, 24.0, -1.0, 24.0]))
    with pytest.raises(ValueError, match="solver.multi_start"):
        CasadiSolver(objective, 24.0, multi_start=0)
    other = MPCObjective(FirstOrderJointModel.paper_motors(), robot.kinematics, cost, 5, 2)
    problem = _random_problem(robot, 1, 5, torch.Generator().manual_seed(0))
    with pytest.raises(TypeError, match="JointMLPPredictor"):
        CasadiSolver(other, 24.0).solve(problem)
