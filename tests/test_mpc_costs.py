"""NMPC cost terms, horizon rollout and objective (docs/model.md#nmpc, eqs. [2]–[6])."""

import math

import pytest
import torch

from nnmpc.geometry import link_obstacle_distances
from nnmpc.mpc.costs import (
    ClearancePenalty,
    CostContext,
    JointLimitPenalty,
    JointVelocityPenalty,
    MPCCost,
    ObstacleCost,
    TrackingCost,
    build_cost,
    paper_cost,
)
from nnmpc.mpc.objective import MPCObjective, fallback_plan, shift_plan
from nnmpc.mpc.rollout import HorizonRollout, MPCProblem, Obstacles, Prediction, hold_plan
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.robot import build_robot

F64 = torch.float64
THETA0 = torch.tensor([[0.0, 0.6, -1.2, 0.6]], dtype=F64)


@pytest.fixture(scope="module")
def robot():
    return build_robot()


LIM, VEL = math.radians(170.0), math.radians(400.0)


def _context(n=4, sample_time=0.5, lower=-LIM, upper=LIM, velocity=VEL):
    """A CostContext with the same limits on every joint."""
    return CostContext(sample_time, torch.full((n,), lower, dtype=F64), torch.full((n,), upper, dtype=F64),
                       torch.full((n,), velocity, dtype=F64))


def _prediction(theta=None, theta_now=None, ee=None, desired=None, distances=None):
    """A hand-made Prediction (B, N_P) = (1, 3) for the term tests."""
    B, n_p, n = 1, 3, 4
    theta = torch.zeros(B, n_p, n, dtype=F64) if theta is None else theta
    theta_now = torch.zeros(B, n, dtype=F64) if theta_now is None else theta_now
    ee = torch.zeros(B, n_p, 3, dtype=F64) if ee is None else ee
    desired = torch.zeros(B, n_p, 3, dtype=F64) if desired is None else desired
    distances = torch.full((B, n_p, 4, 2), 0.5, dtype=F64) if distances is None else distances
    clearance = (
        distances.flatten(2).amin(-1)
        if distances.shape[-1]
        else torch.full((B, n_p), math.inf, dtype=F64)
    )
    return Prediction(
        theta, theta_now, torch.zeros(B, n_p, n, dtype=F64), ee, desired, distances, clearance
    )


def _problem(robot, n_p=5, batch=1, spheres=True, boxes=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    theta = THETA0.expand(batch, -1) + 0.2 * torch.randn(batch, 4, generator=g, dtype=F64)
    theta_prev = theta - 0.05 * torch.randn(batch, 4, generator=g, dtype=F64)
    desired = torch.tensor([0.5, 0.3, 0.4], dtype=F64).expand(batch, n_p, 3)
    steps = torch.arange(1, n_p + 1, dtype=F64)[None, :, None, None]
    sph = (torch.tensor([0.6, 0.0, 0.0], dtype=F64) + 0.02 * steps).expand(batch, -1, 1, -1)
    obs = Obstacles(
        sph if spheres else None,
        torch.tensor([0.1], dtype=F64) if spheres else None,
        torch.tensor([[[0.30, -0.20, 0.20]]], dtype=F64) if boxes else None,
        torch.full((1, 3), 0.07, dtype=F64) if boxes else None,
    )
    return MPCProblem(theta, theta_prev, desired, obs)


# ----------------------------------------------------------------------------- eq. [4] terms
def test_tracking_term_is_eq4_with_smoothed_distance():
    term = TrackingCost(weight=10.0, d_min=0.0, d_max=2.4, epsilon=1e-3)
    ee = torch.tensor([[[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [3.0, 0.0, 0.0]]], dtype=F64)
    out = term(_prediction(ee=ee))
    assert out.shape == (1, 3)
    d = torch.tensor([0.0, math.sqrt(0.25 + 1e-6) - 1e-3, 2.4], dtype=F64)  # last one clamped
    expected = 10.0 * (d.exp() - 1.0) / (math.exp(2.4) - 1.0)
    assert torch.allclose(out[0], expected, atol=1e-12)
    assert out[0, 0] == 0.0 and abs(float(out[0, 2]) - 10.0) < 1e-12
    exact = TrackingCost(epsilon=0.0)(_prediction(ee=ee))
    assert abs(float(exact[0, 1]) - 10.0 * (math.exp(0.5) - 1) / (math.exp(2.4) - 1)) < 1e-12


def test_obstacle_term_is_eq4_and_clamped():
    d = torch.tensor([0.0, 0.3, 2.0], dtype=F64)
    dist = d[None, :, None, None].expand(1, 3, 4, 2).clone()
    out = ObstacleCost(weight=0.9, d_min=0.0, d_max=1.2, smoothing=0.0)(_prediction(distances=dist))
    dc = d.clamp(0.0, 1.2)
    expected = 0.9 * ((-dc).exp() - math.exp(-1.2)) / (1.0 - math.exp(-1.2))
    assert torch.allclose(out[0], expected, atol=1e-12)
    assert abs(float(out[0, 0]) - 0.9) < 1e-12 and out[0, 2] == 0.0
    penetrating = ObstacleCost()(_prediction(distances=torch.full((1, 3, 4, 2), -0.1, dtype=F64)))
    assert torch.allclose(penetrating, torch.full_like(penetrating, 0.9))  # clamped at D_Omin
    none = ObstacleCost()(_prediction(distances=torch.zeros(1, 3, 4, 0, dtype=F64)))
    assert torch.equal(none, torch.zeros(1, 3, dtype=F64))


def test_obstacle_soft_min_is_close_below_the_exact_min():
    g = torch.Generator().manual_seed(1)
    dist = 0.1 + 0.5 * torch.rand(1, 3, 4, 2, generator=g, dtype=F64)
    pred = _prediction(distances=dist)
    tau = 1e-3
    soft = ObstacleCost(smoothing=tau).distance(pred)
    exact = ObstacleCost(smoothing=0.0).distance(pred)
    assert torch.equal(exact, pred.clearance)
    assert bool((soft <= exact).all()) and bool((exact - soft <= tau * math.log(8) + 1e-12).all())


# ----------------------------------------------------------------------------- penalties
def test_joint_velocity_penalty_zero_inside_positive_outside():
    T, limit = 0.5, math.radians(400.0)
    term = JointVelocityPenalty(limit_deg=400.0, weight=10.0)
    term.bind(_context(sample_time=T, velocity=1.0))  # limit_deg overrides the robot's
    inside = 0.999 * limit * T * torch.arange(1, 4, dtype=F64)[None, :, None].expand(1, 3, 4)
    assert torch.equal(term(_prediction(theta=inside)), torch.zeros(1, 3, dtype=F64))
    # the first difference is taken from θ(k): a jump there violates at step 1 only
    theta = torch.zeros(1, 3, 4, dtype=F64)
    now = torch.zeros(1, 4, dtype=F64)
    now[0, 2] = -1.01 * limit * T
    out = term(_prediction(theta=theta, theta_now=now))
    assert out[0, 0] > 0 and out[0, 1] == 0 and out[0, 2] == 0
    excess = 0.01 * limit
    assert abs(float(out[0, 0]) - 10.0 * excess**2) < 1e-9
    robots = JointVelocityPenalty(weight=10.0)  # per joint, from the robot
    robots.bind(_context(sample_time=T, velocity=limit))
    assert torch.equal(robots(_prediction(theta=theta, theta_now=now)), out)
    unbound = JointVelocityPenalty()
    with pytest.raises(RuntimeError, match="bind"):
        unbound(_prediction())


def test_joint_limit_penalty_zero_inside_positive_outside():
    lim = torch.full((4,), math.radians(170.0), dtype=F64)
    term = JointLimitPenalty(weight=1000.0)
    term.bind(_context())
    inside = (0.999 * lim).expand(1, 3, 4).clone()
    inside[0, 1] *= -1
    assert torch.equal(term(_prediction(theta=inside)), torch.zeros(1, 3, dtype=F64))
    outside = inside.clone()
    outside[0, 1, 3] = -1.01 * lim[3]
    outside[0, 2, 0] = 1.02 * lim[0]
    out = term(_prediction(theta=outside))
    assert out[0, 0] == 0 and out[0, 1] > 0 and out[0, 2] > 0
    assert abs(float(out[0, 2]) - 1000.0 * (0.02 * float(lim[0])) ** 2) < 1e-9
    # asymmetric limits per joint (e.g. Panda's joint 4 in [-3.07, -0.07] rad), with a margin
    asym = JointLimitPenalty(weight=1.0, margin=0.01)
    asym.bind(CostContext(0.5, torch.tensor([-1.0, -3.0718], dtype=F64), torch.tensor([1.0, -0.0698], dtype=F64),
                          torch.ones(2, dtype=F64)))
    theta = torch.tensor([[[0.0, -1.0], [0.0, -0.065], [0.0, -3.08]]], dtype=F64)
    pred = Prediction(theta, theta[:, 0], theta, theta[..., :1].expand(1, 3, 3), theta[..., :1].expand(1, 3, 3),
                      torch.zeros(1, 3, 1, 0, dtype=F64), torch.full((1, 3), math.inf, dtype=F64))
    out = asym(pred)
    assert out[0, 0] == 0
    assert abs(float(out[0, 1]) - (-0.065 + 0.0798) ** 2) < 1e-12  # above upper − margin
    assert abs(float(out[0, 2]) - (-3.0618 + 3.08) ** 2) < 1e-12
    with pytest.raises(ValueError, match="lower < upper"):
        JointLimitPenalty(margin=3.0).bind(_context())


def test_clearance_penalty_zero_inside_positive_outside():
    term = ClearancePenalty(d_safe=0.05, weight=1.0e4)
    dist = torch.full((1, 3, 4, 2), 0.0501, dtype=F64)
    assert torch.equal(term(_prediction(distances=dist)), torch.zeros(1, 3, dtype=F64))
    dist[0, 1, 2, 1] = 0.04
    dist[0, 2, 0, 0] = -0.02  # penetration
    out = term(_prediction(distances=dist))
    assert out[0, 0] == 0
    assert abs(float(out[0, 1]) - 1.0e4 * 0.01**2) < 1e-9
    assert abs(float(out[0, 2]) - 1.0e4 * 0.07**2) < 1e-9
    assert torch.equal(
        term(_prediction(distances=torch.zeros(1, 3, 4, 0, dtype=F64))),
        torch.zeros(1, 3, dtype=F64),
    )


def test_paper_cost_terms_and_breakdown_sum():
    cost = paper_cost(_context())
    assert set(cost.terms) == {
        "tracking",
        "obstacle",
        "joint_velocity",
        "joint_limits",
        "clearance",
    }
    pure = paper_cost(_context(), clearance=False)
    assert "clearance" not in pure.terms
    dist = torch.full((1, 3, 4, 2), 0.03, dtype=F64)
    pred = _prediction(
        ee=torch.full((1, 3, 3), 0.2, dtype=F64),
        distances=dist,
        theta=torch.full((1, 3, 4), 3.2, dtype=F64),
    )
    total, parts = cost(pred)
    assert total.shape == (1,) and all(p.shape == (1, 3) for p in parts.values())
    assert torch.allclose(total, sum(p.sum(-1) for p in parts.values()))
    assert all(float(p.sum()) > 0 for k, p in parts.items() if k != "joint_velocity")
    assert float(pure(pred)[0]) < float(total)
    with pytest.raises(ValueError, match="d_safe=-1.0 is invalid"):
        ClearancePenalty(d_safe=-1.0)
    with pytest.raises(ValueError, match="d_max=-1.0 is invalid"):
        TrackingCost(d_max=-1.0)
    with pytest.raises(ValueError, match="at least one"):
        MPCCost({"clearance": None})
    with pytest.raises(ValueError, match="cost.terms.obstacle: smoothing=-1 is invalid"):
        build_cost({"terms": {"obstacle": {"_target_": "nnmpc.mpc.costs.ObstacleCost", "smoothing": -1}}},
                   _context())


def test_cost_buffers_follow_to():
    cost = paper_cost(_context()).to(torch.float32)
    lim = cost.terms["joint_limits"]
    assert lim.upper.dtype == torch.float32 and lim.lower.dtype == torch.float32


# ----------------------------------------------------------------------------- rollout
def test_hold_plan_and_shift():
    plan = torch.arange(2 * 4, dtype=F64).view(1, 2, 4)
    held = hold_plan(plan, 5)
    assert held.shape == (1, 5, 4) and torch.equal(held[:, 2:], plan[:, 1:].expand(1, 3, 4))
    assert torch.equal(hold_plan(plan, 2), plan)
    with pytest.raises(ValueError, match="control horizon"):
        hold_plan(plan, 1)
    shifted = shift_plan(plan)
    assert torch.equal(shifted[:, 0], plan[:, 1]) and torch.equal(shifted[:, 1], plan[:, 1])
    bad = torch.tensor([[[float("nan"), 1e9, -float("inf"), 3.0]] * 2], dtype=F64)
    fb = fallback_plan(bad, (1, 2, 4), 24.0, F64)
    assert torch.equal(fb[0, 0], torch.tensor([0.0, 24.0, -24.0, 3.0], dtype=F64))
    assert torch.equal(fallback_plan(None, (2, 2, 4), 24.0, F64), torch.zeros(2, 2, 4, dtype=F64))


def test_rollout_shapes_one_kinematics_call_and_distances(robot, monkeypatch):
    kin = robot.kinematics
    model = FirstOrderJointModel.paper_motors()
    roll = HorizonRollout(model, kin, horizon=5, control_horizon=2)
    problem = _problem(robot, batch=3)
    plan = torch.randn(3, 2, 4, dtype=F64) * 10
    calls = []
    frames = kin.frames
    monkeypatch.setattr(kin, "frames", lambda q: calls.append(q.shape) or frames(q))
    pred = roll(problem, plan)
    assert calls == [(15, 4)]  # all B·N_P configurations in one call
    assert pred.theta.shape == (3, 5, 4) and pred.ee.shape == (3, 5, 3)
    assert pred.distances.shape == (3, 5, 4, 2) and pred.clearance.shape == (3, 5)
    theta = model.rollout(problem.theta, problem.theta_prev, hold_plan(plan, 5))
    assert torch.allclose(pred.theta, theta)
    b, j = 2, 3
    q = theta[b, j][None]
    assert torch.allclose(pred.ee[b, j], frames(q).ee[0])
    direct = link_obstacle_distances(
        kin.capsule_segments(q, frames(q)),
        kin.capsule_radii,
        problem.obstacles.sphere_centers[b, j][None],
        problem.obstacles.sphere_radii,
        problem.obstacles.box_centers,
        problem.obstacles.box_half_extents,
    )
    assert torch.allclose(pred.distances[b, j], direct[0])
    assert torch.allclose(pred.clearance[b, j], direct.min())
    free = roll(_problem(robot, batch=3, spheres=False, boxes=False), plan)
    assert free.distances.shape[-1] == 0 and bool(torch.isinf(free.clearance).all())
    with pytest.raises(ValueError, match="plan"):
        roll(problem, plan[:, :1])


def test_objective_gradient_matches_finite_differences(robot):
    """∂J/∂plan by autograd vs central differences (float64), every term active somewhere."""
    model = FirstOrderJointModel.paper_motors()
    cost = paper_cost(_context(lower=-math.radians(60.0), upper=math.radians(60.0), velocity=math.radians(20.0)))
    obj = MPCObjective(model, robot.kinematics, cost, horizon=4, control_horizon=2)
    problem = _problem(robot, n_p=4, batch=2, seed=3)
    plan = (torch.rand(2, 2, 4, generator=torch.Generator().manual_seed(5), dtype=F64) * 2 - 1) * 20
    ev = obj(problem, plan)
    assert all(float(v.sum()) > 0 for k, v in ev.terms.items() if k != "clearance")
    assert torch.autograd.gradcheck(
        lambda p: obj(problem, p).total,
        (plan.requires_grad_(True),),
        eps=1e-6,
        atol=1e-6,
        rtol=1e-4,
    )
    near = _problem(robot, n_p=4, batch=2, seed=3)
    near.obstacles.sphere_centers = ev.prediction.ee.detach()[:, :, None] + 0.08  # clearance active
    assert float(obj(near, plan.detach()).terms["clearance"].sum()) > 0
    assert torch.autograd.gradcheck(
        lambda p: obj(near, p).total,
        (plan.detach().requires_grad_(True),),
        eps=1e-6,
        atol=1e-6,
        rtol=1e-4,
    )


# ----------------------------------------------------------------------------- analytic derivatives
def _active_jet(robot, seed=3):
    """A prediction and its jet (in the plan entries) where every term is active somewhere:
    tight joint and velocity limits, a sphere 8 cm from the predicted EE path."""
    model = FirstOrderJointModel.paper_motors()
    cost = paper_cost(_context(lower=-math.radians(60.0), upper=math.radians(60.0), velocity=math.radians(20.0)))
    obj = MPCObjective(model, robot.kinematics, cost, horizon=4, control_horizon=2)
    problem = _problem(robot, n_p=4, batch=3, seed=seed)
    plan = (torch.rand(3, 2, 4, generator=torch.Generator().manual_seed(5), dtype=F64) * 2 - 1) * 20
    problem.obstacles.sphere_centers = obj(problem, plan).prediction.ee[:, :, None] + 0.08
    seed_plan = torch.eye(8, dtype=F64).view(1, 2, 4, 8)
    pred, jet = obj.rollout.jet(problem, plan, seed_plan)
    return obj, problem, plan, pred, jet


class _TrackingMajorizer(TrackingCost):
    """φ(D0 + (‖e‖² − ‖e0‖²)/(2 s0)) with e0 of a fixed prediction: the function whose
    Hessian TrackingCost.second_order uses (and whose gradient at e0 is the exact one)."""

    def __init__(self, e0):
        super().__init__()
        self.s0 = (e0.pow(2).sum(-1) + self.epsilon**2).sqrt()
        self.sq0 = e0.pow(2).sum(-1)

    def forward(self, prediction):
        e = prediction.ee - prediction.desired
        d = self.s0 - self.epsilon + (e.pow(2).sum(-1) - self.sq0) / (2 * self.s0)
        return (self.scale * self.offset) * torch.expm1(d.clamp(self.d_min, self.d_max))


def test_term_second_order_matches_autograd(robot):
    """Every term's closed form: values of forward(), the exact gradient (autograd through the
    prediction's fields), the Hessian of the term in its fields pulled back (the majorizer's for
    tracking); the sum over terms is the objective's gradient in the plan."""
    from nnmpc.mpc.costs import autograd_second_order

    obj, problem, plan, pred, jet = _active_jet(robot)
    total_grad = torch.zeros(3, 8, dtype=F64)
    for name, term in obj.cost.terms.items():
        value, grad, hess = term.second_order(pred, jet)
        ref_value, ref_grad, ref_hess = autograd_second_order(term, pred, jet)
        assert float(ref_value.abs().sum()) > 0, name  # active
        torch.testing.assert_close(value, term(pred), atol=1e-12, rtol=0)
        torch.testing.assert_close(grad, ref_grad, atol=1e-9, rtol=1e-9)
        if name == "tracking":
            _, _, ref_hess = autograd_second_order(_TrackingMajorizer(pred.ee - pred.desired), pred, jet)
        torch.testing.assert_close(hess, ref_hess, atol=1e-8, rtol=1e-8)
        assert bool((torch.linalg.eigvalsh(hess) > -1e-9 * hess.abs().amax()).all()), name  # PSD
        total_grad += grad
    total, _, grad, _ = obj.cost.second_order(pred, jet)
    p = plan.clone().requires_grad_(True)
    (auto,) = torch.autograd.grad(obj(problem, p).total.sum(), p)
    # the first-order model's tangents are central differences (rounding ~1e-11 rad per rad)
    torch.testing.assert_close(grad, auto.flatten(1), atol=1e-6, rtol=1e-7)
    torch.testing.assert_close(total_grad, grad)
    torch.testing.assert_close(total, obj(problem, plan).total, atol=1e-12, rtol=0)


def test_second_order_of_inactive_penalties_is_zero(robot):
    problem = _problem(robot, batch=2, boxes=False)
    problem.theta_prev = problem.theta.clone()
    problem.obstacles.sphere_centers = problem.obstacles.sphere_centers + 5.0  # far away
    obj = MPCObjective(FirstOrderJointModel.paper_motors(), robot.kinematics, paper_cost(_context()), 5, 2)
    plan = torch.zeros(2, 2, 4, dtype=F64)
    pred, jet = obj.rollout.jet(problem, plan, torch.eye(8, dtype=F64).view(1, 2, 4, 8))
    for name in ("joint_velocity", "joint_limits", "clearance"):
        value, grad, hess = obj.cost.terms[name].second_order(pred, jet)
        assert float(value.abs().max()) == 0 and grad is None and hess is None, name
    free = _problem(robot, batch=2, spheres=False, boxes=False)
    pred, jet = obj.rollout.jet(free, plan, torch.eye(8, dtype=F64).view(1, 2, 4, 8))
    value, grad, _ = obj.cost.terms["obstacle"].second_order(pred, jet)
    assert float(value.abs().max()) == 0 and grad is None


def test_exact_minimum_obstacle_term_second_order(robot):
    """smoothing = 0: D_O is the smallest pair; its derivative is that pair's."""
    from nnmpc.mpc.costs import autograd_second_order

    _, _, _, pred, jet = _active_jet(robot, seed=4)
    term = ObstacleCost(smoothing=0.0)
    value, grad, hess = term.second_order(pred, jet)
    _, ref_grad, ref_hess = autograd_second_order(term, pred, jet)
    torch.testing.assert_close(value, term(pred))
    torch.testing.assert_close(grad, ref_grad, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(hess, ref_hess, atol=1e-9, rtol=1e-9)


# ----------------------------------------------------------------------------- redundancy terms
def _theta_jet(theta):
    """A prediction whose decision variables are its own predicted angles θ̂ (B, N_P, n): the
    jet's ∂θ̂ is the identity, so gradients and Hessians are those in θ̂."""
    from nnmpc.mpc.rollout import PredictionJet

    b, n_p, n = theta.shape
    d = n_p * n
    eye = torch.eye(d, dtype=F64).view(1, n_p, n, d).expand(b, -1, -1, -1)
    pred = Prediction(theta, theta[:, 0], torch.zeros_like(theta), torch.zeros(b, n_p, 3, dtype=F64),
                      torch.zeros(b, n_p, 3, dtype=F64), torch.zeros(b, n_p, 1, 0, dtype=F64),
                      torch.full((b, n_p), math.inf, dtype=F64))
    zeros = torch.zeros(b, n_p, 3, d, dtype=F64)
    return pred, PredictionJet(eye, torch.zeros_like(eye), zeros, torch.zeros(b, n_p, 1, 0, d, dtype=F64))


def _fd_gradient(term, theta, h=1e-6):
    flat = theta.flatten(1)
    grad = torch.zeros_like(flat)
    for k in range(flat.shape[1]):
        e = torch.zeros_like(flat)
        e[:, k] = h
        up, down = (_theta_jet((flat + s * e).view_as(theta))[0] for s in (1, -1))
        grad[:, k] = (term(up).sum(-1) - term(down).sum(-1)) / (2 * h)
    return grad


def _panda_context():
    from nnmpc.mpc.costs import CostContext

    return CostContext.of(build_robot("panda"), 0.1)


def test_posture_term_is_zero_at_the_nominal_posture_and_its_derivatives_are_exact():
    from nnmpc.mpc.costs import PostureCost, autograd_second_order

    ctx = _panda_context()
    term = PostureCost(weight=1e-3, joint_weights=[1, 2, 1, 1, 0.5, 1, 1])
    term.bind(ctx)
    assert term.active  # 7 joints > 6: on by default
    at_nominal = ctx.theta0.expand(2, 3, 7).clone()
    value, grad, hess = term.second_order(*_theta_jet(at_nominal))
    assert float(value.abs().max()) == 0 and float(grad.abs().max()) == 0
    theta = at_nominal + 0.3 * torch.randn(2, 3, 7, generator=torch.Generator().manual_seed(0), dtype=F64)
    pred, jet = _theta_jet(theta)
    value, grad, hess = term.second_order(pred, jet)
    r = theta - ctx.theta0
    w = torch.tensor([1, 2, 1, 1, 0.5, 1, 1], dtype=F64)
    torch.testing.assert_close(value, 1e-3 * (w * r * r).sum(-1), atol=1e-15, rtol=0)
    torch.testing.assert_close(value, term(pred), atol=1e-15, rtol=0)
    torch.testing.assert_close(grad, _fd_gradient(term, theta), atol=1e-9, rtol=0)
    _, _, ref_hess = autograd_second_order(term, pred, jet)
    torch.testing.assert_close(hess, ref_hess, atol=1e-12, rtol=0)  # quadratic: Gauss–Newton is exact
    torch.testing.assert_close(hess[0], torch.diag(2e-3 * w.repeat(3)), atol=1e-15, rtol=0)


def test_posture_term_is_off_for_arms_of_six_or_fewer_joints_unless_asked():
    from nnmpc.mpc.costs import CostContext, PostureCost

    for name, on in (("panda", True), ("ur5", False), ("paper4dof", False)):
        robot = build_robot(name)
        term = PostureCost()
        term.bind(CostContext.of(robot, 0.1))
        assert term.active is on, name
        theta = torch.full((1, 2, robot.n_joints), 0.4, dtype=F64)
        pred, jet = _theta_jet(theta)
        value, grad, hess = term.second_order(pred, jet)
        assert (float(value.abs().max()) > 0) is on and (grad is not None) is on
    forced = PostureCost(active=True, nominal=[0.0] * 6)
    forced.bind(CostContext.of(build_robot("ur5"), 0.1))
    assert forced.active
    with pytest.raises(ValueError, match="active='sometimes' is invalid"):
        PostureCost(active="sometimes")
    with pytest.raises(ValueError, match="nominal: expected 7 values"):
        PostureCost(nominal=[0.0] * 4).bind(_panda_context())
    with pytest.raises(ValueError, match="joint_weights=\\[-1.0\\] is invalid"):
        PostureCost(joint_weights=[-1.0])


def test_the_paper_cost_config_has_the_posture_term_and_it_leaves_the_paper_arm_alone():
    from omegaconf import OmegaConf

    from nnmpc.runner import CONF_DIR

    cfg = OmegaConf.load(f"{CONF_DIR}/cost/paper.yaml")
    cost = build_cost(cfg, CostContext.of(build_robot(), 0.5))
    assert "posture" in cost.terms and not cost.terms["posture"].active


def _tilted(theta0, angle):
    """Panda configurations (1, 2, 7): θ0 (hand pointing down), and joint 6 bent by ``angle``."""
    theta = theta0.expand(1, 2, 7).clone()
    theta[0, 1, 5] += angle
    return theta


def test_orientation_term_is_zero_inside_the_cone_and_its_derivatives_match_finite_differences():
    from nnmpc.mpc.costs import ToolOrientationPenalty

    ctx = _panda_context()
    term = ToolOrientationPenalty(direction=[0, 0, -2], half_angle_deg=20.0, weight=10.0)
    term.bind(ctx)
    inside = _tilted(ctx.theta0, math.radians(15.0))  # 15° off the vertical: inside
    value, grad, hess = term.second_order(*_theta_jet(inside))
    assert float(value.abs().max()) == 0 and grad is None and hess is None
    outside = _tilted(ctx.theta0, math.radians(35.0))
    pred, jet = _theta_jet(outside)
    value, grad, hess = term.second_order(pred, jet)
    expected = 10.0 * (math.cos(math.radians(20.0)) - math.cos(math.radians(35.0))) ** 2
    assert value[0, 0].item() == 0 and abs(value[0, 1].item() - expected) < 1e-12
    torch.testing.assert_close(value, term(pred), atol=1e-15, rtol=0)
    torch.testing.assert_close(grad, _fd_gradient(term, outside), atol=1e-8, rtol=0)
    # Gauss–Newton: 2 weight ∂rᵀ∂r with r = sqrt(value / weight) of the active step
    r = lambda th: (term(_theta_jet(th)[0])[0, 1] / 10.0).sqrt()  # noqa: E731
    dr = torch.autograd.functional.jacobian(r, outside).flatten()
    torch.testing.assert_close(hess[0], 20.0 * torch.outer(dr, dr), atol=1e-9, rtol=0)


def test_orientation_term_checks_its_values_and_casadi_refuses_it():
    from nnmpc.mpc.costs import ToolOrientationPenalty

    ctx = _panda_context()
    bad = {"direction": [0, 0, 0]}, {"half_angle_deg": 200.0}, {"weight": float("nan")}
    for kw, key in zip(bad, ("direction", "half_angle_deg", "weight"), strict=True):
        spec = {"terms": {"orientation": {"_target_": "nnmpc.mpc.costs.ToolOrientationPenalty", **kw}}}
        with pytest.raises(ValueError, match=f"cost.terms.orientation: {key}="):
            build_cost(spec, ctx)
    with pytest.raises(RuntimeError, match="bind"):
        ToolOrientationPenalty()(_theta_jet(ctx.theta0.expand(1, 1, 7).clone())[0])
    casadi = pytest.importorskip("casadi")
    assert casadi is not None
    from nnmpc.mpc.solvers.casadi_nlp import CasadiSolver
    from nnmpc.predictors.joint_mlp import JointMLPPredictor

    robot = build_robot("panda")
    cost = MPCCost({"tracking": TrackingCost(), "orientation": ToolOrientationPenalty()}).bind(ctx)
    obj = MPCObjective(JointMLPPredictor(n_joints=7, dtype=F64), robot.kinematics, cost, 10, 3)
    with pytest.raises(TypeError, match="'orientation' \\(ToolOrientationPenalty\\) has no CasADi form"):
        CasadiSolver(obj, robot.u_max)


def test_casadi_posture_term_equals_the_torch_one():
    pytest.importorskip("casadi")
    from nnmpc.mpc.costs import PostureCost
    from nnmpc.mpc.solvers.casadi_nlp import CasadiSolver
    from nnmpc.predictors.joint_mlp import JointMLPPredictor

    robot = build_robot("panda")
    ctx = CostContext.of(robot, 0.1)
    g = torch.Generator().manual_seed(2)
    model = JointMLPPredictor(n_joints=7, hidden=6, generator=g, dtype=F64)
    model.freeze_hidden()
    posture = PostureCost(weight=0.1, joint_weights=[1, 2, 3, 1, 1, 1, 2])
    cost = MPCCost({"tracking": TrackingCost(), "posture": posture})
    obj = MPCObjective(model, robot.kinematics, cost.bind(ctx), 3, 2)
    solver = CasadiSolver(obj, robot.u_max)
    th = ctx.theta0 + 0.3 * torch.randn(2, 7, generator=g, dtype=F64)
    problem = MPCProblem(th, th.clone(), robot.kinematics.ee_position(th)[:, None].expand(2, 3, 3).clone(),
                         Obstacles(), torch.zeros(2, 7, dtype=F64))
    plan = robot.u_max * (2 * torch.rand(2, 2, 7, generator=g, dtype=F64) - 1)
    total, terms = solver.casadi_objective(problem, plan)
    with torch.no_grad():
        ref = obj(problem, plan)
    assert float(ref.terms["posture"].abs().min()) > 0
    torch.testing.assert_close(terms["posture"], ref.terms["posture"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(total, ref.total, rtol=1e-12, atol=1e-9)
