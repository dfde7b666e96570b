"""Joint MLPs that see every joint's input (``inputs="all"`` / ``"all+prev"``, torque-driven arms):
the nets against a written-out reference, the rollout fast path against stepping, the coupled
input-offset estimate (batched damped Newton on the n × n Jacobian), the Lyapunov law and the
disturbance estimator for n = 6, 7."""

from __future__ import annotations

import pytest
import torch

from nnmpc.adaptation.lyapunov import LyapunovOptimizer
from nnmpc.estimation import InputDisturbance, Transition
from nnmpc.estimation.input_offset import solve_input_offset
from nnmpc.predictors.joint_mlp import ALL_INPUTS, JointMLPPredictor

F64 = torch.float64


def _model(inputs="all+prev", n=7, batch=3, seed=0, hidden=6, target="increment"):
    g = torch.Generator().manual_seed(seed)
    n_in = 2 * n + n * (2 if inputs == "all+prev" else 1)
    off = 0.1 * torch.randn(n, n_in, generator=g, dtype=F64)
    scale = 0.5 + torch.rand(n, n_in, generator=g, dtype=F64)
    m = JointMLPPredictor(n_joints=n, hidden=hidden, inputs=inputs, target=target, dtype=F64, generator=g,
                          in_offset=off, in_scale=scale).expand(batch)
    with torch.no_grad():
        m.w_out.copy_(0.3 * torch.randn(m.w_out.shape, generator=g, dtype=F64))
    th = torch.randn(batch, n, generator=g, dtype=F64)
    tp = th - 0.1 * torch.randn(batch, n, generator=g, dtype=F64)
    u = 5 * torch.randn(batch, 4, n, generator=g, dtype=F64)
    up = 5 * torch.randn(batch, n, generator=g, dtype=F64)
    return m, g, th, tp, u, up


def _kw(m, up):
    return {"u_prev": up} if m.uses_previous_input else {}


def _reference(m, b, th, tp, u, up):
    """Joint by joint, written out: z_i = (θ, Δθ, u(k)[, u(k−1)]) through joint i's net."""
    out = []
    for i in range(m.n_joints):
        z = torch.cat([th, th - tp, u] + ([up] if m.uses_previous_input else []))
        h = torch.tanh(m.W1[i] @ ((z - m.in_offset[i]) / m.in_scale[i]) + m.b1[i])
        x = m.w_out[b, i, :-1] @ h + m.w_out[b, i, -1]
        out.append(x if m.target == "angle" else th[i] + x)
    return torch.stack(out)


@pytest.mark.parametrize("inputs", ALL_INPUTS)
@pytest.mark.parametrize("target", ["angle", "increment"])
def test_step_equals_the_written_out_nets(inputs, target):
    m, _, th, tp, u, up = _model(inputs, target=target)
    assert m.couples_inputs and m.n_inputs == (28 if inputs == "all+prev" else 21)
    assert m.uses_previous_input == (inputs == "all+prev")
    with torch.no_grad():
        got = m.step(th, tp, u[:, 0], **_kw(m, up))
        ref = torch.stack([_reference(m, b, th[b], tp[b], u[b, 0], up[b]) for b in range(3)])
        torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
        # every joint's net sees every joint's input: changing u_7 moves joint 1's prediction
        bumped = u[:, 0].clone()
        bumped[:, -1] += 3.0
        assert not torch.allclose(m.step(th, tp, bumped, **_kw(m, up))[:, 0], got[:, 0])
        phi = m.features(th, tp, u[:, 0], **_kw(m, up))
        torch.testing.assert_close((phi * m.w_out).sum(-1), m.output(th, tp, u[:, 0], **_kw(m, up)))


@pytest.mark.parametrize("inputs", ALL_INPUTS)
@pytest.mark.parametrize("trainable", [False, True])
def test_rollout_fast_path_equals_stepping(inputs, trainable):
    m, g, th, tp, _, up = _model(inputs)
    if not trainable:
        m.freeze_hidden()
    for horizon in (1, 5, 3):  # cached input maps per horizon
        u = 5 * torch.randn(3, horizon, 7, generator=g, dtype=F64)
        with torch.no_grad():
            roll = m.rollout(th, tp, u, **_kw(m, up))
            cur, prev, u_prev, steps = th, tp, up, []
            for j in range(horizon):
                nxt = m.step(cur, prev, u[:, j], u_prev if m.uses_previous_input else None)
                steps.append(nxt)
                prev, cur, u_prev = cur, nxt, u[:, j]
        torch.testing.assert_close(roll, torch.stack(steps, 1), rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("inputs", ALL_INPUTS)
def test_rollout_gradients_and_causality(inputs):
    m, g, th, tp, u, up = _model(inputs, n=6, batch=2)
    x = (u[:, :3] / 5).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda v: m.rollout(th, tp, 5 * v, **_kw(m, up)), (x,), eps=1e-6, atol=1e-7)
    m.rollout(th, tp, 5 * x, **_kw(m, up))[:, 0, 0].sum().backward()
    # joint 1's first prediction depends on every joint's u(k), on nothing later
    assert bool((x.grad[:, 0] != 0).all()) and torch.equal(x.grad[:, 1:], torch.zeros_like(x.grad[:, 1:]))


@pytest.mark.parametrize("inputs", ALL_INPUTS)
@pytest.mark.parametrize("n", [6, 7])
def test_coupled_input_offset_reproduces_the_transition(inputs, n):
    m, g, th, tp, u, up = _model(inputs, n=n)
    true = 0.5 * torch.randn(3, n, generator=g, dtype=F64)
    th_next = m.step(th, tp, u[:, 0], **_kw(m, up), input_offset=true)
    est = solve_input_offset(m, th_next, th, tp, u[:, 0], up if m.uses_previous_input else None,
                             iterations=12, bound=100.0)
    assert torch.allclose(m.step(th, tp, u[:, 0], **_kw(m, up), input_offset=est), th_next, atol=1e-10, rtol=0)
    # batched equals looped (each row its own n x n system, with its own output layer)
    for b in range(3):
        single = m.expand(3)
        with torch.no_grad():
            single.w_out.copy_(m.w_out[b:b + 1].expand(3, -1, -1))
        single = single.expand(3)
        rows = [x[b:b + 1].expand(3, *x.shape[1:]) for x in (th_next, th, tp, u[:, 0], up)]
        one = solve_input_offset(single, *rows[:4], rows[4] if m.uses_previous_input else None, iterations=12,
                                      bound=100.0)
        torch.testing.assert_close(one[0], est[b], rtol=1e-9, atol=1e-9)


def test_coupled_input_offset_is_bounded_and_finite():
    m, g, th, tp, u, up = _model("all+prev", n=7)
    far = th + 5.0  # a transition no input explains
    bound = torch.linspace(1.0, 7.0, 7, dtype=F64)
    est = solve_input_offset(m, far, th, tp, u[:, 0], up, bound=bound)
    assert bool(torch.isfinite(est).all()) and bool((est.abs() <= bound + 1e-12).all())
    # an output layer that ignores the inputs (zero weights): a singular J, the step stays finite (0)
    with torch.no_grad():
        m.w_out.zero_()
    est = solve_input_offset(m, far, th, tp, u[:, 0], up)
    assert torch.equal(est, torch.zeros_like(est))


@pytest.mark.parametrize("n", [6, 7])
def test_lyapunov_bound_for_n_joints(n):
    m, g, th, tp, u, up = _model("all+prev", n=n, batch=4)
    with torch.no_grad():
        nxt = m.step(th, tp, u[:, 0], up) + 0.05 * torch.randn(4, n, generator=g, dtype=F64)
        e = nxt - m.step(th, tp, u[:, 0], up)
    opt = LyapunovOptimizer(m.adaptable_parameters(), lam=0.9, eta=0.01)
    m.one_step_loss(nxt, th, tp, u[:, 0], up).backward()
    opt.step()
    with torch.no_grad():
        eps = nxt - m.step(th, tp, u[:, 0], up)
    assert eps.shape == (4, n) and bool((eps.abs() < 0.9 * e.abs()).all())


@pytest.mark.parametrize("n", [6, 7])
def test_input_disturbance_estimator_for_n_joints(n):
    m, g, th, tp, u, up = _model("all+prev", n=n, batch=2)
    true = 0.2 * torch.randn(2, n, generator=g, dtype=F64)  # a sample's change of the load: Newton's 4 steps
    th_next = m.step(th, tp, u[:, 0], up, input_offset=true)
    est = InputDisturbance(noise_scale=None).attach(m, torch.full((n,), 50.0, dtype=F64))
    tr = Transition(th_next, th, tp, u[:, 0], up, torch.tensor([True, False]))
    y, usable = est.raw(tr)
    assert y is not None and y.shape == (2, n) and usable.tolist() == [True, False]
    est.update(y, usable)
    _, v = est.offsets()
    assert v is not None and torch.equal(v[1], torch.zeros(n, dtype=F64))
    with torch.no_grad():
        again = m.step(th, tp, u[:, 0], up, input_offset=v)  # the offset as the NMPC problem carries it
    torch.testing.assert_close(again[0], th_next[0], rtol=0, atol=1e-8)
    assert not torch.allclose(again[1], th_next[1])


def test_unknown_inputs_are_refused():
    with pytest.raises(ValueError, match="inputs"):
        JointMLPPredictor(n_joints=6, inputs="everything")
