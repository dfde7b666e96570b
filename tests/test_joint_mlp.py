"""The per-joint MLP prediction model (docs/model.md#joint-predictors, eqs. [13]–[15])."""

from __future__ import annotations

import pytest
import torch

from nnmpc.adaptation.lyapunov import LyapunovOptimizer
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.predictors.joint_mlp import JointMLPPredictor

F64 = torch.float64


def _model(seed=0, batch=3, target="increment", scaled=True):
    g = torch.Generator().manual_seed(seed)
    off = torch.randn(4, 9, generator=g, dtype=F64) * 0.1 if scaled else None
    scale = torch.rand(4, 9, generator=g, dtype=F64) + 0.5 if scaled else None
    m = JointMLPPredictor(target=target, dtype=F64, generator=g, in_offset=off, in_scale=scale)
    m = m.expand(batch)
    with torch.no_grad():
        m.w_out.copy_(torch.randn(m.w_out.shape, generator=g, dtype=F64) * 0.3)
    return m, g


def _inputs(g, batch=3, horizon=5):
    th = torch.randn(batch, 4, generator=g, dtype=F64)
    tp = th - 0.2 * torch.randn(batch, 4, generator=g, dtype=F64)
    v = 24 * (2 * torch.rand(batch, horizon, 4, generator=g, dtype=F64) - 1)
    return th, tp, v


def _reference_step(m, b, th, tp, v):
    """Joint-by-joint eq. [15] for instance b, written out: the per-joint nets of Figure 4."""
    out = []
    for i in range(4):
        z = torch.cat([th, th - tp, v[i : i + 1]])  # (θ(k), Δθ(k), V_i(k)) ∈ R⁹
        z = (z - m.in_offset[i]) / m.in_scale[i]
        h = torch.tanh(m.W1[i] @ z + m.b1[i])
        x = m.w_out[b, i, :10] @ h + m.w_out[b, i, 10]
        out.append(x if m.target == "angle" else th[i] + x)
    return torch.stack(out)


def test_protocol_and_shapes():
    m, g = _model()
    assert isinstance(m, JointPredictionModel)
    th, tp, v = _inputs(g)
    assert m.step(th, tp, v[:, 0]).shape == (3, 4)
    assert m.rollout(th, tp, v).shape == (3, 5, 4)
    assert m.rollout(th, tp, v[:, :0]).shape == (3, 0, 4)
    phi = m.features(th, tp, v[:, 0])
    assert phi.shape == (3, 4, 11)
    assert torch.equal(phi[..., -1], torch.ones(3, 4, dtype=F64))
    assert bool((phi[..., :-1].abs() < 1).all())
    assert m.w_out.shape == (3, 4, 11) and m.W1.shape == (4, 10, 9) and m.b1.shape == (4, 10)
    assert {"in_offset", "in_scale", "W1", "b1", "w_out"} <= set(m.state_dict())


@pytest.mark.parametrize("target", ["angle", "increment"])
def test_batched_equals_looped_reference(target):
    m, g = _model(target=target)
    th, tp, v = _inputs(g)
    with torch.no_grad():
        batched = m.step(th, tp, v[:, 0])
        ref = torch.stack([_reference_step(m, b, th[b], tp[b], v[b, 0]) for b in range(3)])
        torch.testing.assert_close(batched, ref, rtol=1e-12, atol=1e-12)
        # output = w·φ, in target units
        x = (m.features(th, tp, v[:, 0]) * m.w_out).sum(-1)
        torch.testing.assert_close(m.output(th, tp, v[:, 0]), x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("target", ["angle", "increment"])
def test_rollout_feeds_predictions_back(target):
    m, g = _model(target=target)
    th, tp, v = _inputs(g, horizon=6)
    with torch.no_grad():
        roll = m.rollout(th, tp, v)
        cur, prev, steps = th, tp, []
        for j in range(6):
            nxt = m.step(cur, prev, v[:, j])
            steps.append(nxt)
            prev, cur = cur, nxt
        torch.testing.assert_close(roll, torch.stack(steps, 1), rtol=1e-11, atol=1e-11)
        # each instance alone (single-instance models) gives the same rows
        for b in range(3):
            single = m.expand(3)
            single.w_out = torch.nn.Parameter(m.w_out[b : b + 1].clone())
            torch.testing.assert_close(
                single.rollout(th[b : b + 1], tp[b : b + 1], v[b : b + 1]), roll[b : b + 1]
            )


def test_single_instance_broadcasts_over_batch():
    m, g = _model(batch=1)
    th, tp, v = _inputs(g, batch=5)
    with torch.no_grad():
        r = m.rollout(th, tp, v)
        r_exp = m.expand(5).rollout(th, tp, v)
    torch.testing.assert_close(r, r_exp)


def test_angle_vs_increment_targets():
    m_inc, g = _model(target="increment")
    m_ang = JointMLPPredictor(target="angle", dtype=F64)
    m_ang = m_ang.expand(3)
    m_ang.load_state_dict(m_inc.state_dict())
    th, tp, v = _inputs(g)
    with torch.no_grad():
        x = m_inc.output(th, tp, v[:, 0])
        torch.testing.assert_close(m_ang.output(th, tp, v[:, 0]), x)  # same net, same output
        torch.testing.assert_close(m_inc.step(th, tp, v[:, 0]), th + x)  # increment: θ + x̂
        torch.testing.assert_close(m_ang.step(th, tp, v[:, 0]), x)  # angle: x̂ itself
    nxt = th + 0.1
    torch.testing.assert_close(m_inc.target_of(nxt, th), torch.full_like(th, 0.1))
    torch.testing.assert_close(m_ang.target_of(nxt, th), nxt)
    with pytest.raises(ValueError, match="target"):
        JointMLPPredictor(target="velocity")


def test_rollout_gradcheck_in_voltages():
    m, g = _model(batch=2)
    th, tp, v = _inputs(g, batch=2, horizon=3)
    v = (v / 24).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda u: m.rollout(th, tp, u), (v,), eps=1e-6, atol=1e-7)
    out = m.rollout(th, tp, v)
    out.sum().backward()
    assert v.grad is not None and bool((v.grad[:, 0] != 0).all())
    assert m.w_out.grad is not None and m.W1.grad is None  # hidden frozen by expand()
    # causality: the prediction at step j does not depend on voltages after j
    v2 = v.detach().clone().requires_grad_(True)
    m.rollout(th, tp, v2)[:, 0].sum().backward()
    assert torch.equal(v2.grad[:, 1:], torch.zeros_like(v2.grad[:, 1:]))


def test_instances_adapt_independently():
    m, g = _model(seed=4, batch=2)
    th, tp, v = _inputs(g, batch=2)
    w0 = m.w_out.detach().clone()
    with torch.no_grad():
        nxt = m.step(th, tp, v[:, 0])
    nxt[0] += 0.05  # instance 0 mispredicts
    opt = LyapunovOptimizer(m.adaptable_parameters())
    gamma = m.target_of(nxt, th) - m.output(th, tp, v[:, 0])
    (0.5 * gamma[0].square().sum()).backward()  # only instance 0 has data this sample
    assert torch.equal(m.w_out.grad[1], torch.zeros(4, 11, dtype=F64))
    opt.step()
    assert torch.equal(m.w_out[1].detach(), w0[1])
    assert bool((m.w_out[0].detach() != w0[0]).any(-1).all())

    # and with both mispredicting, each instance's update is what it would get alone
    nxt[1] -= 0.03
    m2, _ = _model(seed=4, batch=2)
    opt2 = LyapunovOptimizer(m2.adaptable_parameters())
    m2.one_step_loss(nxt, th, tp, v[:, 0]).backward()
    opt2.step()
    for b in range(2):
        alone = m2.expand(2)
        alone.w_out = torch.nn.Parameter(w0[b : b + 1].clone())
        o = LyapunovOptimizer(alone.adaptable_parameters())
        alone.one_step_loss(
            nxt[b : b + 1], th[b : b + 1], tp[b : b + 1], v[b : b + 1, 0]
        ).backward()
        o.step()
        torch.testing.assert_close(alone.w_out.detach()[0], m2.w_out.detach()[b])


def test_expand_and_freeze():
    m = JointMLPPredictor(dtype=F64)
    e = m.expand(4)
    assert e.n_instances == 4 and m.n_instances == 1
    assert torch.equal(e.w_out[2], m.w_out[0])
    assert not e.W1.requires_grad and m.W1.requires_grad
    with torch.no_grad():
        e.w_out[0].add_(1.0)
    assert not torch.equal(e.w_out[0], m.w_out[0]) and torch.equal(e.w_out[1], m.w_out[0])
    with pytest.raises(ValueError, match="expand"):
        e.expand(3)
    with pytest.raises(ValueError, match="n_instances"):
        e.step(
            torch.zeros(3, 4, dtype=F64), torch.zeros(3, 4, dtype=F64), torch.zeros(3, 4, dtype=F64)
        )
    assert e.features(
        torch.zeros(3, 4, dtype=F64), torch.zeros(3, 4, dtype=F64), torch.zeros(3, 4, dtype=F64)
    ).shape == (3, 4, 11)


def test_cached_hidden_weights_follow_in_place_changes():
    m, g = _model(batch=1)
    th, tp, v = _inputs(g, batch=1)
    with torch.no_grad():
        r1 = m.rollout(th, tp, v)
        m.W1.mul_(0.5)
        r2 = m.rollout(th, tp, v)
        m.in_scale.mul_(2.0)
        r3 = m.rollout(th, tp, v)
    assert not torch.allclose(r1, r2) and not torch.allclose(r2, r3)
    cur, prev = th, tp
    with torch.no_grad():
        for j in range(v.shape[1]):
            nxt = m.step(cur, prev, v[:, j])
            prev, cur = cur, nxt
    torch.testing.assert_close(r3[:, -1], cur)


def test_trainable_hidden_gets_gradients():
    m = JointMLPPredictor(dtype=F64)
    g = torch.Generator().manual_seed(1)
    th, tp, v = _inputs(g, batch=4)
    m.rollout(th, tp, v).square().sum().backward()
    assert m.W1.grad is not None and bool((m.W1.grad != 0).any())


def test_input_validation():
    m = JointMLPPredictor()
    z = torch.zeros(2, 4)
    with pytest.raises(ValueError, match="theta"):
        m.step(torch.zeros(2, 3), z, z)
    with pytest.raises(ValueError, match="theta_prev"):
        m.step(z, torch.zeros(1, 4), z)
    with pytest.raises(ValueError, match="inputs"):
        m.rollout(z, z, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="in_scale"):
        JointMLPPredictor(in_scale=torch.zeros(9))
    with pytest.raises(ValueError, match="broadcast"):
        JointMLPPredictor(in_offset=torch.zeros(3, 9))


def test_repeated_problems_use_their_instance():
    """r·B rows (problem-major, as multi-start builds them): rows b·r … use instance b."""
    m, g = _model(batch=2)
    th, tp, v = _inputs(g, batch=2)
    r = 3
    with torch.no_grad():
        ref = m.rollout(th, tp, v)
        rep = m.rollout(
            th.repeat_interleave(r, 0), tp.repeat_interleave(r, 0), v.repeat_interleave(r, 0)
        )
        step = m.step(
            th.repeat_interleave(r, 0), tp.repeat_interleave(r, 0), v[:, 0].repeat_interleave(r, 0)
        )
    torch.testing.assert_close(rep, ref.repeat_interleave(r, 0))
    torch.testing.assert_close(step, ref[:, 0].repeat_interleave(r, 0))


# ---------------------------------------------------------------- the previous-voltage input
PREV = "paper+prev_voltage"


def _prev_model(seed=0, batch=3, target="increment", trainable=False):
    g = torch.Generator().manual_seed(seed)
    off = torch.randn(4, 10, generator=g, dtype=F64) * 0.1
    scale = torch.rand(4, 10, generator=g, dtype=F64) + 0.5
    m = JointMLPPredictor(
        target=target, inputs=PREV, dtype=F64, generator=g, in_offset=off, in_scale=scale
    )
    m = m.expand(batch, freeze_hidden=not trainable)
    with torch.no_grad():
        m.w_out.copy_(torch.randn(m.w_out.shape, generator=g, dtype=F64) * 0.3)
    return m, g


def _reference_step_prev(m, b, th, tp, v, vp):
    """Eq. [15] with z_i = (θ(k), Δθ(k), V_i(k), V_i(k−1)) ∈ R¹⁰, joint by joint."""
    out = []
    for i in range(4):
        z = torch.cat([th, th - tp, v[i : i + 1], vp[i : i + 1]])
        z = (z - m.in_offset[i]) / m.in_scale[i]
        h = torch.tanh(m.W1[i] @ z + m.b1[i])
        x = m.w_out[b, i, :10] @ h + m.w_out[b, i, 10]
        out.append(x if m.target == "angle" else th[i] + x)
    return torch.stack(out)


def test_prev_voltage_shapes_and_flag():
    m, g = _prev_model()
    assert isinstance(m, JointPredictionModel)
    assert m.uses_previous_input and not JointMLPPredictor().uses_previous_input
    assert m.n_inputs == 10 and m.W1.shape == (4, 10, 10) and m.in_scale.shape == (4, 10)
    assert JointMLPPredictor().n_inputs == 9
    th, tp, v = _inputs(g)
    vp = 24 * (2 * torch.rand(3, 4, generator=g, dtype=F64) - 1)
    assert m.step(th, tp, v[:, 0], vp).shape == (3, 4)
    assert m.rollout(th, tp, v, vp).shape == (3, 5, 4)
    assert m.rollout(th, tp, v[:, :0], vp).shape == (3, 0, 4)
    assert m.features(th, tp, v[:, 0], vp).shape == (3, 4, 11)
    assert "paper+prev_voltage" in repr(m)
    with pytest.raises(ValueError, match="inputs"):
        JointMLPPredictor(inputs="paper+everything")


@pytest.mark.parametrize("target", ["angle", "increment"])
def test_prev_voltage_batched_equals_reference(target):
    m, g = _prev_model(target=target)
    th, tp, v = _inputs(g)
    vp = 24 * (2 * torch.rand(3, 4, generator=g, dtype=F64) - 1)
    with torch.no_grad():
        got = m.step(th, tp, v[:, 0], vp)
        ref = torch.stack(
            [_reference_step_prev(m, b, th[b], tp[b], v[b, 0], vp[b]) for b in range(3)]
        )
        torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
        x = (m.features(th, tp, v[:, 0], vp) * m.w_out).sum(-1)
        torch.testing.assert_close(m.output(th, tp, v[:, 0], vp), x, rtol=1e-12, atol=1e-12)
        # the previous voltage matters
        assert not torch.allclose(m.step(th, tp, v[:, 0], vp + 5.0), got)


@pytest.mark.parametrize("trainable", [False, True])
def test_prev_voltage_rollout_shifts_voltages(trainable):
    """Step 0 sees voltage_prev, step j > 0 sees voltages[:, j−1] (frozen: cached voltage map;
    trainable: rebuilt every call)."""
    m, g = _prev_model(trainable=trainable)
    for horizon in (1, 6, 3):
        th, tp, v = _inputs(g, horizon=horizon)
        vp = 24 * (2 * torch.rand(3, 4, generator=g, dtype=F64) - 1)
        with torch.no_grad():
            roll = m.rollout(th, tp, v, vp)
            cur, prev, v_prev, steps = th, tp, vp, []
            for j in range(horizon):
                nxt = m.step(cur, prev, v[:, j], v_prev)
                steps.append(nxt)
                prev, cur, v_prev = cur, nxt, v[:, j]
        torch.testing.assert_close(roll, torch.stack(steps, 1), rtol=1e-11, atol=1e-11)


def test_prev_voltage_required_and_paper_ignores_it():
    m, g = _prev_model()
    th, tp, v = _inputs(g)
    for call in (
        lambda: m.step(th, tp, v[:, 0]),
        lambda: m.rollout(th, tp, v),
        lambda: m.features(th, tp, v[:, 0]),
        lambda: m.output(th, tp, v[:, 0]),
        lambda: m.one_step_loss(th, th, tp, v[:, 0]),
    ):
        with pytest.raises(ValueError, match="u_prev"):
            call()
    with pytest.raises(ValueError, match=r"u_prev must be \(B, n\)"):
        m.step(th, tp, v[:, 0], torch.zeros(3, 3, dtype=F64))
    paper, g = _model()
    junk = torch.full((3, 4), 1e6, dtype=F64)
    with torch.no_grad():
        torch.testing.assert_close(paper.step(th, tp, v[:, 0], junk), paper.step(th, tp, v[:, 0]))
        torch.testing.assert_close(paper.rollout(th, tp, v, junk), paper.rollout(th, tp, v))
        torch.testing.assert_close(
            paper.one_step_loss(th, th, tp, v[:, 0], junk), paper.one_step_loss(th, th, tp, v[:, 0])
        )


def test_prev_voltage_rollout_gradients_and_causality():
    m, g = _prev_model(batch=2)
    th, tp, v = _inputs(g, batch=2, horizon=3)
    v = (v / 24).requires_grad_(True)
    vp = torch.rand(2, 4, generator=g, dtype=F64).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda u, p: m.rollout(th, tp, u, p), (v, vp), eps=1e-6, atol=1e-7
    )
    # step 0 depends on V(k−1) and V(k) only, not on later voltages
    m.rollout(th, tp, v, vp)[:, 0].sum().backward()
    assert torch.equal(v.grad[:, 1:], torch.zeros_like(v.grad[:, 1:]))
    assert bool((vp.grad != 0).all()) and bool((v.grad[:, 0] != 0).all())
    # step 1 depends on V(k) twice: as its own previous voltage and through θ̂(k+1)
    v.grad = None
    m.rollout(th, tp, v, vp.detach())[:, 1].sum().backward()
    assert bool((v.grad[:, :2] != 0).all()) and torch.equal(
        v.grad[:, 2], torch.zeros(2, 4, dtype=F64)
    )


def test_prev_voltage_cache_follows_in_place_changes():
    m, g = _prev_model(batch=1)
    th, tp, v = _inputs(g, batch=1)
    vp = torch.zeros(1, 4, dtype=F64)
    with torch.no_grad():
        r1 = m.rollout(th, tp, v, vp)
        m.W1.mul_(0.5)
        r2 = m.rollout(th, tp, v, vp)
        m.in_offset.add_(0.3)
        r3 = m.rollout(th, tp, v, vp)
    assert not torch.allclose(r1, r2) and not torch.allclose(r2, r3)
    cur, prev, v_prev = th, tp, vp
    with torch.no_grad():
        for j in range(v.shape[1]):
            nxt = m.step(cur, prev, v[:, j], v_prev)
            prev, cur, v_prev = cur, nxt, v[:, j]
    torch.testing.assert_close(r3[:, -1], cur)


def test_lyapunov_on_prev_voltage_model_meets_the_bound():
    """The law of docs/model.md#eq-25 acts on φ computed with V(k−1): |ε| < λ|e| after one step."""
    m, g = _prev_model(seed=2, batch=2)
    th, tp, v = _inputs(g, batch=2)
    vp = 24 * (2 * torch.rand(2, 4, generator=g, dtype=F64) - 1)
    with torch.no_grad():
        nxt = m.step(th, tp, v[:, 0], vp) + 0.05 * torch.randn(2, 4, generator=g, dtype=F64)
        e = nxt - m.step(th, tp, v[:, 0], vp)
    opt = LyapunovOptimizer(m.adaptable_parameters(), lam=0.9, eta=0.01)
    m.one_step_loss(nxt, th, tp, v[:, 0], vp).backward()
    opt.step()
    with torch.no_grad():
        eps = nxt - m.step(th, tp, v[:, 0], vp)
    assert bool((eps.abs() < 0.9 * e.abs()).all())


# ----------------------------------------------------------------------------- forward-mode jets
def _jacobian(m, th, tp, v, vp, extra):
    """Autograd ∂θ̂/∂inputs (B, H, n, H·n), problem by problem (rows are independent)."""
    def f(x):
        return m.rollout(th, tp, x, u_prev=vp, **extra).sum(0)

    jac = torch.autograd.functional.jacobian(f, v)  # (H, n, B, H, n)
    return torch.stack([jac[:, :, b].reshape(*jac.shape[:2], -1) for b in range(v.shape[0])])


@pytest.mark.parametrize("inputs", ["paper", PREV])
@pytest.mark.parametrize("instances", [1, 3])
@pytest.mark.parametrize("target", ["angle", "increment"])
def test_rollout_jet_is_the_rollout_and_its_jacobian(inputs, instances, target):
    """rollout_jet = rollout, and its tangents along the identity = the autograd Jacobian, for
    both input kinds and targets, shared or per-instance output layers, with both offsets."""
    m, g = (_prev_model if inputs == PREV else _model)(seed=4, batch=instances, target=target)
    th, tp, v = _inputs(g, batch=3, horizon=4)
    vp = 24 * (2 * torch.rand(3, 4, generator=g, dtype=F64) - 1) if inputs == PREV else None
    extra = {"offset": 0.01 * torch.randn(3, 4, generator=g, dtype=F64),
             "input_offset": torch.randn(3, 4, generator=g, dtype=F64)}
    eye = torch.eye(16, dtype=F64).view(1, 4, 4, 16)
    value, tangent = m.rollout_jet(th, tp, v, eye, u_prev=vp, **extra)
    with torch.no_grad():  # the same code computes both values: equal bit for bit
        assert torch.equal(value, m.rollout(th, tp, v, u_prev=vp, **extra))
    assert torch.allclose(tangent, _jacobian(m, th, tp, v, vp, extra), atol=1e-12, rtol=0)
    # per-row tangents along 2 random directions: the Jacobian applied to them
    dirs = torch.randn(3, 4, 4, 2, generator=g, dtype=F64)
    _, t2 = m.rollout_jet(th, tp, v, dirs, u_prev=vp, **extra)
    assert torch.allclose(t2, torch.einsum("bhnk,bkd->bhnd", tangent, dirs.reshape(3, 16, 2)), atol=1e-12)
    with pytest.raises(ValueError, match="d_inputs"):
        m.rollout_jet(th, tp, v, eye[:, :2], u_prev=vp)


@pytest.mark.parametrize("inputs", ["paper", PREV])
def test_instance_rows_evaluate_any_subset_of_a_campaigns_rows(inputs):
    """Under ``instance_rows(index)`` a block of rows takes instance index[r] for row r (output
    layer; the offsets are the block's rows, as a problem's rows are selected): any subset of the
    r·B problem-major rows, in any order, gives those rows' values and tangents bit for bit (each
    robot's products do not depend on the others)."""
    m, g = (_prev_model if inputs == PREV else _model)(seed=5, batch=3)
    th, tp, v = _inputs(g, batch=3, horizon=4)
    vp = 24 * (2 * torch.rand(3, 4, generator=g, dtype=F64) - 1) if inputs == PREV else None
    offsets = {"offset": 0.01 * torch.randn(3, 4, generator=g, dtype=F64),
               "input_offset": torch.randn(3, 4, generator=g, dtype=F64)}
    r = 2
    rows = [x.repeat_interleave(r, 0) for x in (th, tp, v)]
    vp_rows = None if vp is None else vp.repeat_interleave(r, 0)
    off_rows = {k: x.repeat_interleave(r, 0) for k, x in offsets.items()}
    eye = torch.eye(16, dtype=F64).view(1, 4, 4, 16)
    with torch.no_grad():
        full = m.rollout(*rows, u_prev=vp_rows, **offsets)
        full_v, full_t = m.rollout_jet(*rows, eye, u_prev=vp_rows, **offsets)
        pick = torch.tensor([5, 0, 3])  # robots 2, 0, 1
        picked = {k: x[pick] for k, x in off_rows.items()}
        with m.instance_rows(pick // r):
            sub = m.rollout(*(x[pick] for x in rows), u_prev=None if vp_rows is None else vp_rows[pick], **picked)
            sub_v, sub_t = m.rollout_jet(*(x[pick] for x in rows), eye,
                                         u_prev=None if vp_rows is None else vp_rows[pick], **picked)
        with pytest.raises(ValueError, match="instance rows"), m.instance_rows(pick[:2] // r):
            m.rollout(*(x[pick] for x in rows), u_prev=None if vp_rows is None else vp_rows[pick])
    assert torch.equal(sub, full[pick]) and torch.equal(sub_v, full_v[pick]) and torch.equal(sub_t, full_t[pick])
    assert not torch.equal(sub[0], sub[1])  # the robots differ
    assert m._rows is None  # the block restores the model
