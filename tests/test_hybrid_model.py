"""The hybrid prediction model (nominal URDF dynamics + residual MLPs, ``model=hybrid``): nominal
equals the plant, the velocity estimate, batched equals looped, forward-mode derivatives against
finite differences, the Lyapunov law's a-posteriori bound on its updates, and the config."""

from __future__ import annotations

import pytest
import torch

from nnmpc.adaptation.lyapunov import LyapunovOptimizer
from nnmpc.estimation.input_offset import solve_input_offset
from nnmpc.predictors.hybrid import HybridPredictor
from nnmpc.robot import Plant
from nnmpc.robot.arm import build_robot

f64 = torch.float64


def _trajectory(robot, batch: int = 3, steps: int = 6, seed: int = 0, amplitude: float = 0.03, plant_robot=None,
                payload: float = 0.0):
    """θ (steps+1, B, n), θ̇ (steps+1, B, n) and u (steps, B, n) of the plant from random states near
    θ0 under piecewise random inputs of ``amplitude``·u_max."""
    g = torch.Generator().manual_seed(seed)
    n = robot.n_joints
    plant = Plant(plant_robot or robot, batch_size=batch)
    theta0 = torch.tensor(robot.run_defaults["theta0"], dtype=f64)
    plant.reset(theta0 + 0.3 * (2 * torch.rand(batch, n, generator=g, dtype=f64) - 1),
                0.2 * (2 * torch.rand(batch, n, generator=g, dtype=f64) - 1))
    if payload:  # after the reset (which restores the nominal masses)
        plant.set_link_mass(n, float(robot.link_masses[-1]) + payload)
    th, vel, us = [plant.theta.clone()], [plant.theta_dot.clone()], []
    for k in range(steps):
        if k % 2 == 0:
            u = amplitude * robot.u_max * (2 * torch.rand(batch, n, generator=g, dtype=f64) - 1)
        us.append(u)
        th.append(plant.step(u))
        vel.append(plant.theta_dot.clone())
    return torch.stack(th), torch.stack(vel), torch.stack(us)


@pytest.fixture(scope="module")
def panda():
    return build_robot("panda")


def test_zero_residual_is_the_nominal_plant(panda):
    """With the output layer at zero and the true state, the prediction is the plant's RK4 (10
    substeps) up to the integration errors: 3e-8 rad at 8 substeps (the plant's own RK4 error is
    ~1e-8 here), 1e-4 rad at the default 1 (T = 0.1 s); velocities to 10× that, rad/s."""
    th, vel, u = _trajectory(panda, steps=4)
    for substeps, tol in ((8, 3e-8), (1, 1e-4)):
        model = HybridPredictor(panda, 0.1, substeps=substeps)
        assert not bool(model.w_out.any())
        q, v = model.predict_from_state(th[0], vel[0], u.transpose(0, 1))
        assert torch.allclose(q, th[1:].transpose(0, 1), atol=tol, rtol=0)
        assert torch.allclose(v, vel[1:].transpose(0, 1), atol=10 * tol, rtol=0)


def test_velocity_estimate_recovers_the_plants(panda):
    """Shooting from θ(k−1), θ(k), u(k−1) recovers θ̇(k) of the nominal plant to 1e-3 rad/s (the
    model's integration error at 1 substep; the backward difference is off by ~1e-2)."""
    th, vel, u = _trajectory(panda, steps=4)
    model = HybridPredictor(panda, 0.1)
    for k in range(1, 5):
        est = model.velocity(th[k], th[k - 1], u[k - 1])
        assert (est - vel[k]).abs().max() < 1e-3
    diff = (th[4] - th[3]) / 0.1 - vel[4]
    assert diff.abs().max() > 1e-2  # the finite difference is not what is tested above


def test_rollout_matches_plant_from_measurements(panda):
    """From measured angles only (θ(k), θ(k−1), u(k−1)), 5 steps predicted within 1e-4 rad."""
    th, _, u = _trajectory(panda, steps=7)
    model = HybridPredictor(panda, 0.1)
    pred = model.rollout(th[2], th[1], u[2:7].transpose(0, 1), u[1])
    assert (pred - th[3:8].transpose(0, 1)).abs().max() < 1e-4


def _random_weights(model: HybridPredictor, seed: int, scale: float = 1e-3) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        model.w_out.copy_(scale * torch.randn(model.w_out.shape, generator=g, dtype=f64))


def test_batched_equals_looped(panda):
    """B = 3 instances with their own output layers: each row of one batched rollout (values and
    tangents) equals that robot alone, to 1e-12 (rounding of the batched matrix products)."""
    th, _, u = _trajectory(panda, steps=5)
    batched = HybridPredictor(panda, 0.1, n_instances=3)
    _random_weights(batched, 1)
    inputs = u[1:5].transpose(0, 1).contiguous()
    tangent = torch.randn(1, 4, 7, 5, generator=torch.Generator().manual_seed(2), dtype=f64)
    val, jac = batched.rollout_jet(th[1], th[0], inputs, tangent, u[0])
    for b in range(3):
        single = HybridPredictor(panda, 0.1)
        with torch.no_grad():
            single.w_out.copy_(batched.w_out[b : b + 1])
        v1, j1 = single.rollout_jet(th[1][b : b + 1], th[0][b : b + 1], inputs[b : b + 1], tangent, u[0][b : b + 1])
        assert torch.allclose(val[b : b + 1], v1, atol=1e-12, rtol=0)
        assert torch.allclose(jac[b : b + 1], j1, atol=1e-12, rtol=0)
    # a multi-start batch (2 rows per robot, problem-major) reads the instances as the joint MLPs do
    rep = batched.rollout(th[1].repeat_interleave(2, 0), th[0].repeat_interleave(2, 0),
                          inputs.repeat_interleave(2, 0), u[0].repeat_interleave(2, 0))
    assert torch.allclose(rep[::2], val, atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_forward_mode_derivatives_match_finite_differences(name):
    """rollout_jet's tangents (pinocchio's ABA derivatives through Lawson RK4 and the residual)
    equal central differences of rollout to 1e-6 relative (truncation ~1e-9 at step 1e-5 N m)."""
    robot = build_robot(name)
    th, _, u = _trajectory(robot, steps=5, seed=3)
    model = HybridPredictor(robot, 0.1)
    _random_weights(model, 4, 1e-2)
    n = robot.n_joints
    inputs = u[1:5].transpose(0, 1).contiguous()
    tangent = torch.randn(3, 4, n, 4, generator=torch.Generator().manual_seed(5), dtype=f64)
    val, jac = model.rollout_jet(th[1], th[0], inputs, tangent, u[0])
    assert torch.allclose(val, model.rollout(th[1], th[0], inputs, u[0]), atol=1e-13, rtol=0)
    eps = 1e-5
    fd = torch.stack([(model.rollout(th[1], th[0], inputs + eps * tangent[..., i], u[0])
                       - model.rollout(th[1], th[0], inputs - eps * tangent[..., i], u[0])) / (2 * eps)
                      for i in range(4)], -1)
    assert (fd - jac).abs().max() <= 1e-6 * jac.abs().max()
    # autograd through rollout (the autograd solvers) gives the same derivative
    x = inputs.clone().requires_grad_(True)
    weights = torch.randn(3, 4, n, dtype=f64)
    (grad,) = torch.autograd.grad((model.rollout(th[1], th[0], x, u[0]) * weights).sum(), x)
    assert torch.allclose((grad[..., None] * tangent).sum((1, 2)), (weights[..., None] * jac).sum((1, 2)),
                          atol=1e-10, rtol=1e-8)


def test_lyapunov_bound_holds_on_its_updates(panda):
    """On a mismatched plant (1 kg payload), the law's update of the residual's output layer
    leaves an a-posteriori error within λ|e| on every row (|ε| < λ|e|, docs/model.md#theorem-1), computed from the
    model's features held at the a-priori velocity estimate (the affine output the law adapts), and
    also for the model's full prediction after the update (its velocity estimate re-shot with the
    new weights: the affine form is its first-order expansion; measured |ε|/|e| ≤ 0.65 here)."""
    th, _, u = _trajectory(panda, batch=2, steps=8, payload=1.0, seed=6)
    model = HybridPredictor(panda, 0.1, n_instances=2)
    lam = 0.9
    opt = LyapunovOptimizer([model.w_out], lam=lam, eta=0.01)
    for k in range(2, 8):
        x = th[k + 1]
        with torch.no_grad():
            phi = model.features(th[k], th[k - 1], u[k], u[k - 1])
            before = model.output(th[k], th[k - 1], u[k], u[k - 1])
        e = x - before
        nominal = before - (phi * model.w_out).sum(-1)
        opt.zero_grad()
        model.one_step_loss(x, th[k], th[k - 1], u[k], u[k - 1]).backward()
        opt.step()
        with torch.no_grad():
            eps = x - (nominal + (phi * model.w_out).sum(-1))
        assert bool((eps.abs() < lam * e.abs() + 1e-15).all())
        with torch.no_grad():
            actual = x - model.output(th[k], th[k - 1], u[k], u[k - 1])
        assert bool((actual.abs() < lam * e.abs()).all())
        law_eps, law_bound = opt.a_posteriori(model.w_out)
        assert torch.allclose(law_eps, eps.abs(), atol=1e-12)
        assert bool((law_eps <= law_bound + 1e-15).all())
    assert bool(model.w_out.detach().any())


def test_input_offset_reproduces_a_load(panda):
    """The input offset the model solves for (v on u(k) and u(k−1)) reproduces θ(k+1) of a plant
    with a payload to 1e-9 rad."""
    th, _, u = _trajectory(panda, batch=2, steps=4, payload=1.0, seed=7)
    model = HybridPredictor(panda, 0.1)
    v = solve_input_offset(model, th[3], th[2], th[1], u[2], u[1], bound=panda.u_max)
    pred = model.step(th[2], th[1], u[2], u[1], input_offset=v)
    assert (pred - th[3]).abs().max() < 1e-9
    assert (model.step(th[2], th[1], u[2], u[1]) - th[3]).abs().max() > 1e-4  # there was a load to explain


def test_bad_input_and_config():
    robot = build_robot("ur5")
    with pytest.raises(ValueError, match="substeps"):
        HybridPredictor(robot, 0.1, substeps=0)
    with pytest.raises(ValueError, match="sample_time"):
        HybridPredictor(robot, 0.0)
    model = HybridPredictor(robot, 0.1)
    th = torch.zeros(2, 6, dtype=f64)
    with pytest.raises(ValueError, match="u_prev"):
        model.rollout(th, th, torch.zeros(2, 3, 6, dtype=f64))
    assert model.expand(4).w_out.shape == (4, 6, 17)


def test_model_config_builds_the_hybrid():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from nnmpc.cli import conf_dir
    from nnmpc.rundir import register_resolvers

    register_resolvers()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["robot=panda", "model=hybrid"])
    model = instantiate(cfg.model)(robot=build_robot("panda"), sample_time=0.1)
    assert isinstance(model, HybridPredictor) and model.substeps == int(cfg.model.substeps)


def test_output_offset_carries_a_constant_extra_acceleration(panda):
    """A plant that is the hybrid with a constant residual δ* (an extra acceleration δ*/T² on every
    joint): the one-step error of the zero-residual model is δ* to 10 % (the offset's units are
    consistent with the velocity shooting), and held as the output offset it cuts the 6-step error
    more than 20× (the rest: the joint damping acting on the shot velocity)."""
    th0, vel0, u = _trajectory(panda, batch=2, steps=8, seed=8)
    truth = HybridPredictor(panda, 0.1)
    delta = 1e-3 * torch.tensor([1.0, -2.0, 1.5, 0.5, -1.0, 2.0, 0.3], dtype=f64)
    with torch.no_grad():
        truth.w_out[..., -1] = delta
    q, _ = truth.predict_from_state(th0[0], vel0[0], u.transpose(0, 1))
    th = torch.cat([th0[:1], q.transpose(0, 1)])
    model = HybridPredictor(panda, 0.1)
    with torch.no_grad():
        y = th[2] - model.output(th[1], th[0], u[1], u[0])
    assert torch.allclose(y, delta.expand_as(y), rtol=0.1, atol=0)
    future = th[3:9].transpose(0, 1)
    plain = (model.rollout(th[2], th[1], u[2:8].transpose(0, 1), u[1]) - future).abs().max()
    held = (model.rollout(th[2], th[1], u[2:8].transpose(0, 1), u[1], offset=y) - future).abs().max()
    assert held < plain / 20


def test_state_only_residual_keeps_the_nominal_input_gain(panda):
    """``residual_inputs="state"``: from the same state (θ, θ̇), with any output layer, how the
    one-step prediction moves with u(k) is the nominal model's, to rounding (the residual does not
    read u), while the default residual's moves differently; the features do not change with u."""
    th, vel, u = _trajectory(panda, steps=3)
    nominal = HybridPredictor(panda, 0.1)
    state = HybridPredictor(panda, 0.1, residual_inputs="state")
    both = HybridPredictor(panda, 0.1)
    _random_weights(state, 3, scale=0.05)
    _random_weights(both, 3, scale=0.05)
    du = 0.05 * panda.u_max.to(f64) * torch.linspace(-1, 1, 7, dtype=f64)

    def response(m):
        q0, _ = m.predict_from_state(th[1], vel[1], u[1][:, None])
        q1, _ = m.predict_from_state(th[1], vel[1], (u[1] + du)[:, None])
        return q1 - q0

    ref = response(nominal)
    assert torch.allclose(response(state), ref, atol=1e-12, rtol=0)
    assert not torch.allclose(response(both), ref, atol=1e-6, rtol=0)
    f1 = state.features(th[1], th[0], u[1], u[0])
    f2 = state.features(th[1], th[0], u[1] + du, u[0])
    assert torch.equal(f1, f2)
    with pytest.raises(ValueError, match="model.residual_inputs='torque' is invalid"):
        HybridPredictor(panda, 0.1, residual_inputs="torque")
