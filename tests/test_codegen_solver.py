"""solver=pgn_codegen (issue 23): the generated Gauss–Newton model equals the torch one, the C loop
solves to pgn's cost, adaptation needs no rebuild, and it falls back without a compiler."""

import ctypes
import dataclasses
import logging
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from nnmpc.geometry import segment_box_sdf
from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective, fallback_plan
from nnmpc.mpc.rollout import MPCProblem, Obstacles
from nnmpc.mpc.solvers import CodegenGaussNewton, ProjectedGaussNewton
from nnmpc.predictors.checkpoint import load_default_predictor
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.robot import build_robot

ca = pytest.importorskip("casadi")

from nnmpc.mpc.solvers.codegen_problem import GaussNewtonFunctions  # noqa: E402  (needs casadi)

F64 = torch.float64
T = 0.5
HAS_CC = shutil.which("cc") is not None


@pytest.fixture(scope="module")
def robot():
    return build_robot()


@pytest.fixture(scope="module")
def objective(robot):
    model = load_default_predictor(dtype=F64, robot=robot, sample_time=T)
    return MPCObjective(model, robot.kinematics, paper_cost(CostContext.of(robot, T)), 5, 2)


def _problem(robot, b: int, g: torch.Generator, n_p: int = 5, spheres: int = 1, boxes: int = 1,
             offsets: bool = False) -> MPCProblem:
    """Random states near the paper's arm's home, desired points around its hand, spheres drifting
    through the workspace and boxes near the arm (some plans penetrate them)."""
    n = robot.n_joints
    th = torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=F64) + 0.4 * torch.randn(b, n, generator=g, dtype=F64)
    desired = robot.kinematics.ee_position(th)[:, None] + 0.1 * torch.randn(b, n_p, 3, generator=g, dtype=F64)
    centre = torch.tensor([0.35, 0.0, 0.25], dtype=F64)
    sph = centre + 0.25 * torch.randn(b, n_p, spheres, 3, generator=g, dtype=F64) if spheres else None
    box_c = torch.tensor([[[0.30, -0.20, 0.20], [0.0, 0.0, 0.40]]], dtype=F64)[:, :boxes]
    box_h = torch.tensor([[0.07] * 3, [0.1] * 3], dtype=F64)[:boxes]
    obstacles = Obstacles(sph, torch.tensor([0.1, 0.05][:spheres], dtype=F64) if spheres else None,
                          box_c if boxes else None, box_h if boxes else None)
    problem = MPCProblem(th, th - 0.05 * torch.randn(b, n, generator=g, dtype=F64), desired, obstacles,
                         24 * (2 * torch.rand(b, n, generator=g, dtype=F64) - 1))
    if offsets:
        problem = dataclasses.replace(problem, output_offset=0.01 * torch.randn(b, n, generator=g, dtype=F64),
                                      input_offset=torch.randn(b, n, generator=g, dtype=F64))
    return problem


@pytest.mark.parametrize("spheres,boxes,offsets", [(0, 0, False), (2, 0, True), (1, 2, True)])
def test_generated_model_equals_torch_second_order(robot, objective, spheres, boxes, offsets):
    """J, the gradient and the Gauss–Newton Hessian of nnmpc_der equal MPCObjective.second_order at
    random plans (several per-instance output layers), and nnmpc_fields the torch prediction."""
    g = torch.Generator().manual_seed(spheres * 3 + boxes)
    b = 6
    model = objective.model.expand(b)
    with torch.no_grad():
        model.w_out.mul_(1 + 0.05 * torch.randn(b, 1, 1, generator=g, dtype=F64))
    obj = MPCObjective(model, robot.kinematics, objective.cost, 5, 2)
    solver = CodegenGaussNewton(obj, robot.u_max)
    problem = _problem(robot, b, g, spheres=spheres, boxes=boxes, offsets=offsets)
    functions = GaussNewtonFunctions(obj, robot.u_max.numpy(), spheres, boxes)
    layout = SimpleNamespace(offsets={k: b.offset for k, b in functions.nmpc.blocks.items()},
                             n_params=functions.n_params)
    p = solver.pack(problem, layout)
    np.testing.assert_array_equal(p, functions.nmpc.pack(problem, model))
    z = 2 * torch.rand(b, 8, generator=g, dtype=F64) - 1
    ev, grad, hess = obj.second_order(problem, solver.to_plan(z), solver.plan_tangent())
    _, fields, _ = functions.functions
    compared = 0
    for i in range(b):
        held = functions.segment_parameters(z[i].numpy(), p[i])
        j, gi, hi = functions.gauss_newton(z[i].numpy(), p[i])
        np.testing.assert_allclose(j, float(ev.total[i]), rtol=1e-12, atol=1e-10)
        assert np.linalg.eigvalsh(hi).min() > -1e-9 * max(1.0, np.abs(hi).max())  # PSD
        if boxes and bool((ev.prediction.distances[i, :, :, spheres:] < 0).any()):
            continue  # a vertex of the penetrating case: its held lines come from the C loop (compiled test)
        compared += 1
        np.testing.assert_allclose(gi.ravel(), grad[i].numpy(), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(hi, hess[i].numpy(), rtol=1e-8, atol=1e-8)
        th, ee, dist, terms = (np.asarray(v).ravel() for v in fields(z[i].numpy(), p[i], held))
        np.testing.assert_allclose(th, ev.prediction.theta[i].reshape(-1).numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(ee, ev.prediction.ee[i].reshape(-1).numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(dist, ev.prediction.distances[i].reshape(-1).numpy(), rtol=0, atol=1e-12)
        for k, name in enumerate(functions.nmpc.names):
            np.testing.assert_allclose(terms[5 * k: 5 * k + 5], ev.terms[name][i].numpy(), rtol=1e-12, atol=1e-10)
    assert compared >= 2


needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler")


@pytest.fixture(scope="module")
def compiled(robot, objective, tmp_path_factory):
    """A pgn_codegen solver compiled at -O0 (fast to build, the same iterates) and 8 problems."""
    g = torch.Generator().manual_seed(11)
    return CodegenGaussNewton(objective, robot.u_max, opt_level="-O0"), _problem(robot, 8, g)


@needs_cc
def test_solves_to_pgn_cost_and_its_evaluation_is_exact(robot, objective, compiled):
    """From the same warm starts, the C loop reaches pgn's cost or lower (median within 1e-4, each
    within 1 %), its result's cost, terms and prediction equal the torch objective at its plan,
    and a batch equals the problems solved one by one, bit for bit."""
    solver, problem = compiled
    pgn = ProjectedGaussNewton(objective, robot.u_max)
    warm = torch.zeros(8, 2, 4, dtype=F64)
    res = solver.solve(problem, warm)
    assert res.method == "pgn_codegen" and not bool(res.fallback.any())
    ref = pgn.solve(problem, warm)  # two starts against the C loop's one
    ratio = (res.cost / ref.cost).numpy()
    assert np.median(ratio) < 1 + 1e-4 and ratio.max() < 1.01
    ev = pgn.evaluate(problem, res.plan)
    torch.testing.assert_close(res.cost, ev.total, rtol=1e-12, atol=1e-10)
    for name, v in ev.terms.items():
        torch.testing.assert_close(res.terms[name], v, rtol=1e-12, atol=1e-10)
    for f in ("theta", "inputs", "ee", "desired", "distances", "clearance", "theta_now"):
        torch.testing.assert_close(getattr(res.prediction, f), getattr(ev.prediction, f), rtol=1e-12, atol=1e-12)
    assert bool((res.plan.abs() <= robot.u_max + 1e-12).all())
    for i in (0, 5):
        one = solver.solve(problem.select(i), warm[i: i + 1])
        assert torch.equal(one.plan, res.plan[i: i + 1])


@needs_cc
def test_compiled_derivatives_equal_torch(robot, objective, compiled):
    """What each C iteration evaluates (held segment parameters from the C minimiser, the generated
    derivative function, the run-time sparse product J_Fᵀ H_F J_F) equals MPCObjective.second_order,
    penetrated boxes included (the vertex of two envelope lines moves with the segment)."""
    solver, problem = compiled
    lib = solver.library(problem)
    assert lib is not None
    g = torch.Generator().manual_seed(21)
    z = 2 * torch.rand(8, 8, generator=g, dtype=F64) - 1
    ev, grad, hess = objective.second_order(problem, solver.to_plan(z), solver.plan_tangent())
    p = solver.pack(problem, lib.layout)
    assert int((ev.prediction.distances[..., 1:] < -0.03).flatten(1).any(1).sum()) >= 3  # deep in the box
    for i in range(8):
        j, gi, hi = lib.gauss_newton(z[i].numpy(), p[i])
        np.testing.assert_allclose(j, float(ev.total[i]), rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(gi, grad[i].numpy(), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(hi, hess[i].numpy(), rtol=1e-8, atol=1e-8)


@needs_cc
def test_compiled_segment_parameter_gives_the_geometry_modules_distance(compiled):
    """The C loop's segment–box minimiser: the distance at its t equals nnmpc.geometry's exact
    segment–box distance (3000 segments: axis-parallel, points, inside, touching a face)."""
    solver, problem = compiled
    lib = solver.library(problem)
    assert lib is not None
    fn = ctypes.CDLL(str(lib.path)).nnmpc_segment_box_t
    fn.restype = ctypes.c_double
    fn.argtypes = [ctypes.c_void_p] * 4
    g = torch.Generator().manual_seed(1)
    n = 3000
    a = 0.3 * torch.randn(n, 3, generator=g, dtype=F64)
    b = a + 0.3 * torch.randn(n, 3, generator=g, dtype=F64)
    b[:300, 1:] = a[:300, 1:]
    b[300:400] = a[300:400]
    a[400:800] *= 0.1
    b[400:800] *= 0.1
    h = 0.05 + 0.15 * torch.rand(n, 3, generator=g, dtype=F64)
    a[800:900, 0] = h[800:900, 0]
    b[800:900, 0] = h[800:900, 0]
    c = 0.02 * torch.randn(n, 3, generator=g, dtype=F64)
    ref = segment_box_sdf(torch.stack([a, b], 1), c, h).numpy()
    an, bn, cn, hn = (np.ascontiguousarray(v.numpy()) for v in (a, b, c, h))
    t = np.array([fn(an[i].ctypes.data, bn[i].ctypes.data, cn[i].ctypes.data, hn[i].ctypes.data) for i in range(n)])
    q = np.abs(an + t[:, None] * (bn - an) - cn) - hn
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
    assert int((ref < 0).sum()) > 200 and ((t >= 0) & (t <= 1)).all()
    np.testing.assert_allclose(sdf, ref, rtol=0, atol=1e-12)


@needs_cc
def test_adapted_weights_need_no_rebuild(robot, objective, compiled):
    """Changing the output layers and the offsets changes the solution without a new build, and
    the reported cost is the torch cost under the new weights; a second solver reuses the cached
    library without compiling."""
    solver, problem = compiled
    p1 = problem.select(2)
    before = solver.solve(p1, None)
    layouts = dict(solver._layouts)
    model = objective.model
    saved = model.w_out.detach().clone()
    try:
        with torch.no_grad():
            model.w_out.mul_(1.05)
        shifted = dataclasses.replace(p1, input_offset=torch.full((1, 4), 2.0, dtype=F64))
        after = solver.solve(shifted, None)
        assert solver._layouts == layouts  # the same library
        torch.testing.assert_close(after.cost, solver.evaluate(shifted, after.plan).total, rtol=1e-12, atol=1e-10)
        assert float((after.plan - before.plan).abs().max()) > 1e-3
    finally:
        with torch.no_grad():
            model.w_out.copy_(saved)
    again = CodegenGaussNewton(objective, robot.u_max, opt_level="-O0")
    lib = again.library(p1)
    assert lib is not None and not lib.compiled


@pytest.mark.parametrize("starts", [1, 2, 3])
def test_starts_are_the_base_solvers(robot, objective, starts):
    """The numpy starts equal Solver.starts of the sanitised shifted plan: NaN, ±inf and values
    beyond the bound in the previous plan, no previous plan, and one of another shape."""
    solver = CodegenGaussNewton(objective, robot.u_max, multi_start=starts)
    g = torch.Generator().manual_seed(starts)
    prev = 40 * torch.randn(3, 2, 4, generator=g, dtype=F64)
    prev[0, 1, 2], prev[1, 0, 0], prev[2, 1, 3] = float("nan"), float("inf"), -float("inf")
    for plan in (prev, None, prev[:, :1]):
        warm = fallback_plan(plan, (3, 2, 4), robot.u_max, F64)
        np.testing.assert_array_equal(solver._starts(plan, 3), solver.starts(warm).numpy())


def test_without_a_compiler_it_warns_and_solves_with_pgn(robot, objective, caplog):
    """A missing compiler: one warning, then the torch pgn with the same options (same result)."""
    g = torch.Generator().manual_seed(3)
    problem = _problem(robot, 2, g)
    solver = CodegenGaussNewton(objective, robot.u_max, compiler="no-such-cc-nnmpc")
    with caplog.at_level(logging.WARNING):
        res = solver.solve(problem, None)
        solver.solve(problem, None)
    warnings = [r for r in caplog.records if "torch pgn" in r.getMessage()]
    assert len(warnings) == 1 and "no-such-cc-nnmpc" in warnings[0].getMessage()
    ref = ProjectedGaussNewton(objective, robot.u_max, multi_start=solver.multi_start,
                               options=solver.options).solve(problem, None)
    torch.testing.assert_close(res.plan, ref.plan, rtol=0, atol=0)


def test_a_layout_too_large_falls_back_and_is_remembered(robot, objective, caplog):
    """Beyond max_instructions: warn, solve with pgn; the next solver does not pose it again."""
    problem = _problem(robot, 1, torch.Generator().manual_seed(5), spheres=2, boxes=0)
    solver = CodegenGaussNewton(objective, robot.u_max, max_instructions=1000)
    with caplog.at_level(logging.WARNING):
        res = solver.solve(problem, None)
    assert any("solver.max_instructions=1000" in r.getMessage() for r in caplog.records)
    assert bool(torch.isfinite(res.cost).all())
    again = CodegenGaussNewton(objective, robot.u_max, max_instructions=1000)
    import nnmpc.mpc.solvers.codegen_problem as cp

    def no_build(*args, **kwargs):
        raise AssertionError("posed again")

    original, cp.GaussNewtonFunctions = cp.GaussNewtonFunctions, no_build
    try:
        assert again.library(problem) is None
    finally:
        cp.GaussNewtonFunctions = original
    if HAS_CC:  # a larger limit compiles it after all
        assert CodegenGaussNewton(objective, robot.u_max, opt_level="-O0").library(problem) is not None


def test_a_model_casadi_does_not_pose_falls_back(robot, caplog):
    """The first-order model has no CasADi form: warn, solve with pgn."""
    model = FirstOrderJointModel.paper_motors()
    obj = MPCObjective(model, robot.kinematics, paper_cost(CostContext.of(robot, T)), 5, 2)
    solver = CodegenGaussNewton(obj, robot.u_max)
    with caplog.at_level(logging.WARNING):
        res = solver.solve(_problem(robot, 1, torch.Generator().manual_seed(4)), None)
    assert any("JointMLPPredictor" in r.getMessage() for r in caplog.records)
    assert bool(torch.isfinite(res.cost).all())


@pytest.mark.parametrize("inputs", ["paper+prev_voltage", "all+prev"])
def test_panda_generated_model_equals_torch(robot, inputs):
    """Another arm (7 joints, several capsules per link), nets that read their own input or every
    joint's: J, gradient and Hessian equal torch's."""
    panda = build_robot("panda")
    g = torch.Generator().manual_seed(7)
    n = panda.n_joints
    model = JointMLPPredictor(n_joints=n, hidden=6, inputs=inputs, generator=g, dtype=F64)
    obj = MPCObjective(model, panda.kinematics, paper_cost(CostContext.of(panda, T)), 3, 2)
    solver = CodegenGaussNewton(obj, panda.u_max)
    th = 0.5 * torch.randn(2, n, generator=g, dtype=F64)
    problem = MPCProblem(th, th - 0.05 * torch.randn(2, n, generator=g, dtype=F64),
                         panda.kinematics.ee_position(th)[:, None] + 0.1 * torch.randn(2, 3, 3, generator=g, dtype=F64),
                         Obstacles(torch.tensor([0.4, 0.0, 0.4], dtype=F64).expand(2, 3, 1, 3).clone(),
                                   torch.tensor([0.1], dtype=F64)), torch.randn(2, n, generator=g, dtype=F64))
    functions = GaussNewtonFunctions(obj, panda.u_max.numpy(), 1, 0)
    p = functions.nmpc.pack(problem, model)
    z = 2 * torch.rand(2, 2 * n, generator=g, dtype=F64) - 1
    ev, grad, hess = obj.second_order(problem, solver.to_plan(z), solver.plan_tangent())
    for i in range(2):
        j, gi, hi = functions.gauss_newton(z[i].numpy(), p[i])
        np.testing.assert_allclose(j, float(ev.total[i]), rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(gi.ravel(), grad[i].numpy(), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(hi, hess[i].numpy(), rtol=1e-8, atol=1e-8)


def test_bad_option_names_the_key(robot, objective):
    cfg = OmegaConf.load("conf/solver/pgn_codegen.yaml")
    with pytest.raises(ValueError, match="solver.max_iter"):
        instantiate(cfg, max_iter=-1)(objective=objective, u_max=robot.u_max)
    with pytest.raises(ValueError, match="solver.initial_damping"):
        CodegenGaussNewton(objective, robot.u_max, initial_damping=0.0)
    solver = instantiate(cfg)(objective=objective, u_max=robot.u_max)
    assert isinstance(solver, CodegenGaussNewton) and solver.options.max_iter == 8
