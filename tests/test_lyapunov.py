"""The Lyapunov adaptation law (docs/model.md#adaptation, eqs. [24], [25], [49]) and its optimizer."""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys

import pytest
import torch

from nnmpc.adaptation import FrozenOptimizer, LyapunovOptimizer, lyapunov_update, make_adaptation
from nnmpc.predictors.joint_mlp import JointMLPPredictor

F64 = torch.float64


def _rand(*shape, g):
    return torch.randn(*shape, generator=g, dtype=F64)


# ---------------------------------------------------------------- the pure law


@pytest.mark.parametrize("with_prediction", [False, True])
def test_a_posteriori_bound_random(with_prediction):
    g = torch.Generator().manual_seed(0)
    shape = (64, 4)
    w, phi = _rand(*shape, 11, g=g), _rand(*shape, 11, g=g)
    x = 3 * _rand(*shape, g=g)
    pred = x + _rand(*shape, g=g) if with_prediction else None
    lam = 0.05 + 0.9 * torch.rand(shape, generator=g, dtype=F64)
    eta = 10 ** (-3 + 3 * torch.rand(shape, generator=g, dtype=F64))
    w_new, info = lyapunov_update(w, phi, x, pred, lam, eta)
    gamma = x - (w * phi).sum(-1)
    e = gamma if pred is None else x - pred
    eps = x - (w_new * phi).sum(-1)
    # closed form of docs/model.md#eq-25 and the strict bound |ε| < λ|e|
    torch.testing.assert_close(
        eps, lam * e.abs() * gamma / (eta + gamma.abs()), rtol=1e-9, atol=1e-12
    )
    assert bool((eps.abs() < lam * e.abs()).all())
    torch.testing.assert_close(info["eps"], eps)
    torch.testing.assert_close(info["gamma"], gamma)
    torch.testing.assert_close(info["e"], e)
    torch.testing.assert_close(info["ete"], (e**2).sum())
    assert bool(info["valid"].all()) and int(info["n_skipped"]) == 0
    # the update is along φ only: w_new − w ∥ φ
    d = w_new - w
    cos = (d * phi).sum(-1) / (d.norm(dim=-1) * phi.norm(dim=-1))
    torch.testing.assert_close(cos.abs(), torch.ones_like(cos))


def test_hand_computed_case():
    # w = (1, 0), φ = (1, 1), x = 3, x̂ = 2, λ = η = 0.5:
    # Γ = 3 − 1 = 2, e = 1, Ψ = (1,1)/2 · (1 − 0.5·1/(0.5+2)) = (0.4, 0.4),
    # w_new = (1, 0) + 2 (0.4, 0.4) = (1.8, 0.8), ε = 3 − 2.6 = 0.4 = λ|e|Γ/(η+|Γ|).
    w = torch.tensor([1.0, 0.0], dtype=F64)
    phi = torch.tensor([1.0, 1.0], dtype=F64)
    w_new, info = lyapunov_update(
        w, phi, torch.tensor(3.0, dtype=F64), torch.tensor(2.0, dtype=F64), lam=0.5, eta=0.5
    )
    torch.testing.assert_close(w_new, torch.tensor([1.8, 0.8], dtype=F64), rtol=0, atol=1e-15)
    assert float(info["gamma"]) == 2.0 and float(info["e"]) == 1.0
    assert math.isclose(float(info["eps"]), 0.4, abs_tol=1e-15)
    assert math.isclose(float(info["ete"]), 1.0)


def test_paper_constants_one_step_contraction():
    # e = Γ (one-step loop), paper λ = 0.9, η = 0.01: ε = 0.9 Γ |Γ| / (0.01 + |Γ|).
    w = torch.zeros(3, 11, dtype=F64)
    phi = torch.ones(3, 11, dtype=F64)
    x = torch.tensor([1.0, -0.01, 1e-4], dtype=F64)
    w_new, info = lyapunov_update(w, phi, x, None)
    expected = 0.9 * x * x.abs() / (0.01 + x.abs())
    torch.testing.assert_close(info["eps"], expected, rtol=1e-12, atol=0)
    torch.testing.assert_close(x - (w_new * phi).sum(-1), expected, rtol=1e-12, atol=1e-18)


def test_pure_law_skips_non_finite_and_huge_rows():
    g = torch.Generator().manual_seed(1)
    w, phi = _rand(4, 11, g=g), _rand(4, 11, g=g)
    x = _rand(4, g=g)
    x[1] = float("nan")
    x[2] = 1e9
    phi[3, 0] = float("inf")
    w_new, info = lyapunov_update(w, phi, x, None, max_error=1e3)
    assert info["valid"].tolist() == [True, False, False, False]
    assert int(info["n_skipped"]) == 3
    assert bool(torch.isfinite(w_new).all())
    torch.testing.assert_close(w_new[1:], w[1:], rtol=0, atol=0)
    assert not torch.equal(w_new[0], w[0])


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"lam": 1.0}, "lam"),
        ({"lam": 0.0}, "lam"),
        ({"lam": -0.5}, "lam"),
        ({"lam": [0.5, 1.5]}, "lam"),
        ({"lam": float("nan")}, "lam"),
        ({"eta": 0.0}, "eta"),
        ({"eta": -1e-3}, "eta"),
        ({"eta": [0.1, 0.0]}, "eta"),
    ],
)
def test_lambda_eta_validation(kw, name):
    p = torch.zeros(2, 11, requires_grad=True)
    with pytest.raises(ValueError, match=name):
        LyapunovOptimizer([p], **kw)
    with pytest.raises(ValueError, match=name):
        lyapunov_update(torch.zeros(2, 11), torch.ones(2, 11), torch.zeros(2), None, **kw)
    opt = LyapunovOptimizer([p])
    with pytest.raises(ValueError, match=name):
        opt.add_param_group({"params": [torch.zeros(3, 11, requires_grad=True)], **kw})


def test_other_option_validation():
    p = torch.zeros(2, 11, requires_grad=True)
    with pytest.raises(ValueError, match="max_error"):
        LyapunovOptimizer([p], max_error=0.0)
    with pytest.raises(ValueError, match="grad_scale"):
        LyapunovOptimizer([p], grad_scale=-1.0)
    with pytest.raises(ValueError, match="adaptation=.rmsprop. is invalid"):
        make_adaptation("rmsprop", [p])
    with pytest.raises(ValueError, match="no options"):
        make_adaptation("none", [p], lr=0.1)


# ---------------------------------------------------------------- the optimizer


def _model_and_data(g, batch=3, target="angle"):
    model = JointMLPPredictor(target=target, dtype=F64, generator=g).expand(batch)
    with torch.no_grad():
        model.w_out.copy_(_rand(*model.w_out.shape, g=g))
    th = _rand(batch, 4, g=g)
    tp = th - 0.3 * _rand(batch, 4, g=g)
    v = _rand(batch, 4, g=g)
    x = _rand(batch, 4, g=g)
    return model, th, tp, v, x


def test_optimizer_matches_pure_law_from_gradient_alone():
    """φ and Γ are read from the gradient of ½ΣΓ² (bias entry of φ is 1), per instance and joint."""
    g = torch.Generator().manual_seed(2)
    model, th, tp, v, x = _model_and_data(g)
    w0 = model.w_out.detach().clone()
    phi = model.features(th, tp, v)
    expected, info = lyapunov_update(w0, phi, x, None, lam=0.7, eta=0.05)
    opt = LyapunovOptimizer(model.adaptable_parameters(), lam=0.7, eta=0.05)
    opt.zero_grad()
    model.one_step_loss(x, th, tp, v).backward()
    opt.step()
    torch.testing.assert_close(model.w_out.detach(), expected, rtol=1e-10, atol=1e-12)
    state = opt.state[model.w_out]
    torch.testing.assert_close(state["last_eps"], info["eps"], rtol=1e-9, atol=1e-12)
    assert state["step"] == 1 and state["skipped"] == 0
    assert math.isclose(opt.last_info["ete"], float((info["e"] ** 2).sum()), rel_tol=1e-10)
    assert opt.last_info["n_updated"] == 12 and opt.last_info["n_skipped"] == 0
    # a-posteriori errors of the actual model obey the bound (e = Γ here)
    gamma = info["gamma"]
    eps = x - model.output(th, tp, v).detach()
    assert bool((eps.abs() < 0.7 * gamma.abs()).all())


def test_optimizer_context_e_and_phi():
    g = torch.Generator().manual_seed(3)
    model, th, tp, v, x = _model_and_data(g)
    w0 = model.w_out.detach().clone()
    phi = model.features(th, tp, v)
    pred = x - 0.1 * _rand(*x.shape, g=g)  # a prediction made by other weights: e ≠ Γ
    expected, _ = lyapunov_update(w0, phi, x, pred, lam=0.9, eta=0.01)
    opt = LyapunovOptimizer(model.adaptable_parameters())
    model.one_step_loss(x, th, tp, v).backward()
    opt.set_context(e=x - pred)
    opt.step()
    torch.testing.assert_close(model.w_out.detach(), expected, rtol=1e-10, atol=1e-12)

    # features without a unit bias entry: pass φ explicitly
    w = torch.zeros(5, 3, dtype=F64, requires_grad=True)
    feats = _rand(5, 3, g=g)
    y = _rand(5, g=g)
    opt2 = LyapunovOptimizer([w], lam=0.5, eta=0.1)
    (0.5 * ((y - (w * feats).sum(-1)) ** 2).sum()).backward()
    opt2.set_context(phi=feats)
    opt2.step()
    expected2, _ = lyapunov_update(torch.zeros(5, 3, dtype=F64), feats, y, None, 0.5, 0.1)
    torch.testing.assert_close(w.detach(), expected2, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        opt2.set_context(e=torch.zeros(4))
    with pytest.raises(ValueError, match="not managed"):
        opt2.set_context(torch.zeros(5, 3), e=torch.zeros(5))


def test_mean_loss_with_grad_scale():
    g = torch.Generator().manual_seed(4)
    model, th, tp, v, x = _model_and_data(g)
    phi = model.features(th, tp, v)
    expected, _ = lyapunov_update(model.w_out.detach().clone(), phi, x, None)
    opt = LyapunovOptimizer(model.adaptable_parameters(), grad_scale=1 / 12)
    gamma = x - model.output(th, tp, v)
    (0.5 * (gamma**2).mean()).backward()
    opt.step()
    torch.testing.assert_close(model.w_out.detach(), expected, rtol=1e-10, atol=1e-12)


def _teacher_setup(seed=0, batch=2):
    """Teacher and student sharing a well-conditioned hidden layer (orthonormal rows, gain 4)."""
    g = torch.Generator().manual_seed(seed)
    teacher = JointMLPPredictor(target="angle", dtype=F64, generator=g)
    with torch.no_grad():
        q = torch.linalg.qr(_rand(4, 9, 9, g=g))[0]
        extra = _rand(4, 1, 9, g=g) / 3
        teacher.W1.copy_(4 * torch.cat([q, extra], 1))
        teacher.b1.zero_()
    teacher = teacher.expand(batch)
    with torch.no_grad():
        teacher.w_out.copy_(_rand(*teacher.w_out.shape, g=g))
    student = teacher.expand(batch)
    with torch.no_grad():
        student.w_out.copy_(_rand(*student.w_out.shape, g=g))
    return g, teacher, student


def _adaptation_loop(opt, student, teacher, g, steps, batch=2):
    """The plain loop: zero_grad, one-step loss, backward, step. Returns last |Γ| max."""
    err = float("nan")
    for _ in range(steps):
        th = _rand(batch, 4, g=g)
        tp = th - _rand(batch, 4, g=g)
        v = _rand(batch, 4, g=g)
        x = teacher.step(th, tp, v).detach()
        opt.zero_grad()
        loss = student.one_step_loss(x, th, tp, v)
        loss.backward()
        opt.step()
        err = float((2 * loss.detach()).sqrt())
    return err


def _fresh_error(student, teacher, g, n=200):
    """Max |student − teacher| output over n fresh inputs, all instances (shared hidden layer)."""
    th = _rand(n, 4, g=g)
    tp = th - _rand(n, 4, g=g)
    v = _rand(n, 4, g=g)
    with torch.no_grad():
        phi = teacher.features(th, tp, v).unsqueeze(1)  # (n, 1, 4, 11)
        ds = (phi * (student.w_out - teacher.w_out)).sum(-1)  # (n, B, 4)
    return float(ds.abs().max())


def test_teacher_net_lyapunov_converges_to_teacher():
    g, teacher, student = _teacher_setup()
    w_hidden = student.W1.detach().clone()
    opt = make_adaptation("lyapunov", student.adaptable_parameters())  # paper λ = 0.9, η = 0.01
    err = _adaptation_loop(opt, student, teacher, g, steps=3000)
    assert err < 1e-6
    torch.testing.assert_close(student.w_out.detach(), teacher.w_out.detach(), rtol=0, atol=1e-6)
    assert _fresh_error(student, teacher, g) < 1e-6
    assert torch.equal(student.W1.detach(), w_hidden)  # hidden layer untouched


@pytest.mark.parametrize("name, kw", [("sgd", {"lr": 0.05}), ("adam", {"lr": 0.05})])
def test_baselines_run_in_the_same_loop(name, kw):
    g, teacher, student = _teacher_setup(seed=1)
    before = _fresh_error(student, teacher, torch.Generator().manual_seed(9))
    opt = make_adaptation(name, student.adaptable_parameters(), **kw)
    assert isinstance(opt, torch.optim.Optimizer)
    _adaptation_loop(opt, student, teacher, g, steps=600)
    after = _fresh_error(student, teacher, torch.Generator().manual_seed(9))
    assert bool(torch.isfinite(student.w_out).all())
    assert after < 0.3 * before


def test_none_leaves_weights_unchanged():
    g, teacher, student = _teacher_setup(seed=2)
    w0 = student.w_out.detach().clone()
    opt = make_adaptation("none", student.adaptable_parameters())
    assert isinstance(opt, FrozenOptimizer)
    _adaptation_loop(opt, student, teacher, g, steps=5)
    assert torch.equal(student.w_out.detach(), w0)


def test_per_group_lambda_eta():
    g = torch.Generator().manual_seed(5)
    a = torch.zeros(3, 11, dtype=F64, requires_grad=True)
    b = torch.zeros(3, 11, dtype=F64, requires_grad=True)
    opt = LyapunovOptimizer([{"params": [a], "lam": 0.2}, {"params": [b], "lam": 0.8, "eta": 0.5}])
    phi = torch.cat([_rand(3, 10, g=g), torch.ones(3, 1, dtype=F64)], -1)
    x = _rand(3, g=g)
    loss = 0.5 * ((x - (a * phi).sum(-1)) ** 2).sum() + 0.5 * ((x - (b * phi).sum(-1)) ** 2).sum()
    loss.backward()
    opt.step()
    for p, lam, eta in ((a, 0.2, 0.01), (b, 0.8, 0.5)):
        eps = x - (p.detach() * phi).sum(-1)
        torch.testing.assert_close(eps, lam * x.abs() * x / (eta + x.abs()), rtol=1e-9, atol=1e-12)


def test_per_joint_lambda_sequence():
    g = torch.Generator().manual_seed(6)
    model, th, tp, v, x = _model_and_data(g)
    lam = [0.1, 0.3, 0.6, 0.9]
    opt = LyapunovOptimizer(model.adaptable_parameters(), lam=lam)
    gamma = (x - model.output(th, tp, v)).detach()
    model.one_step_loss(x, th, tp, v).backward()
    opt.step()
    eps = x - model.output(th, tp, v).detach()
    lam_t = torch.tensor(lam, dtype=F64)
    torch.testing.assert_close(
        eps, lam_t * gamma.abs() * gamma / (0.01 + gamma.abs()), rtol=1e-8, atol=1e-12
    )


def test_state_dict_round_trip():
    g = torch.Generator().manual_seed(7)
    model, th, tp, v, x = _model_and_data(g)
    opt = LyapunovOptimizer(model.adaptable_parameters(), lam=0.6, eta=0.02)
    for _ in range(3):
        opt.zero_grad()
        model.one_step_loss(x, th, tp, v).backward()
        opt.step()
    buf = io.BytesIO()
    torch.save(opt.state_dict(), buf)
    buf.seek(0)
    sd = torch.load(buf, weights_only=True)
    model2 = model.expand(model.n_instances)
    opt2 = LyapunovOptimizer(model2.adaptable_parameters())  # defaults differ: restored by load
    opt2.load_state_dict(sd)
    assert opt2.param_groups[0]["lam"] == 0.6 and opt2.param_groups[0]["eta"] == 0.02
    s1, s2 = opt.state[model.w_out], opt2.state[model2.w_out]
    assert s2["step"] == s1["step"] == 3 and s2["skipped"] == 0
    torch.testing.assert_close(s2["last_e"], s1["last_e"])
    torch.testing.assert_close(s2["last_eps"], s1["last_eps"])
    # both continue identically
    for m, o in ((model, opt), (model2, opt2)):
        o.zero_grad()
        m.one_step_loss(x + 0.1, th, tp, v).backward()
        o.step()
    torch.testing.assert_close(model.w_out, model2.w_out)
    assert opt2.state[model2.w_out]["step"] == 4


def test_non_finite_error_skipped_weights_finite(caplog):
    g = torch.Generator().manual_seed(8)
    model, th, tp, v, x = _model_and_data(g)
    x = x.clone()
    x[0, 1] = float("nan")  # a dropped measurement of instance 0, joint 2
    x[2, 3] = 1e8  # an absurd one
    w0 = model.w_out.detach().clone()
    opt = LyapunovOptimizer(model.adaptable_parameters(), max_error=10.0)
    model.one_step_loss(x, th, tp, v).backward()
    assert not bool(torch.isfinite(model.w_out.grad[0, 1]).all())
    with caplog.at_level("WARNING", logger="nnmpc.adaptation.lyapunov"):
        opt.step()
    w = model.w_out.detach()
    assert bool(torch.isfinite(w).all())
    torch.testing.assert_close(w[0, 1], w0[0, 1], rtol=0, atol=0)
    torch.testing.assert_close(w[2, 3], w0[2, 3], rtol=0, atol=0)
    changed = (w != w0).any(-1)
    assert int(changed.sum()) == 10
    assert opt.state[model.w_out]["skipped"] == 2
    assert opt.last_info["n_skipped"] == 2 and opt.last_info["n_updated"] == 10
    assert math.isfinite(opt.last_info["ete"])
    assert "skipped 2" in caplog.text


def test_the_law_does_not_import_torch_dynamo(tmp_path):
    """torch.optim.Optimizer guards add_param_group and zero_grad with torch._disable_dynamo,
    which imports torch._dynamo (seconds) at their first call; the law calls them unguarded, so
    a whole default run (Lyapunov law every sample) never pays that import."""
    code = ("import sys, nnmpc; nnmpc.run(['scenario=reach', 'scenario.duration=1.5', 'logger.enabled=false', "
            f"'progress=false'], run_dir={str(tmp_path / 'run')!r}); "
            "print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_own_error_ignores_the_context_and_contracts():
    """``error="own"``: the law uses Γ, its own layer's a-priori error, whatever e the controller
    passes (an offset-corrected prediction's error); every row's a-posteriori error is then within
    (1 − λ)|Γ| ≤ |ε| < λ|Γ| of the target, a contraction, where the context's e can make the gain
    1 − λ|e|/(η + |Γ|) negative (|e| > |Γ|/λ) and move the layer away from the target."""
    g = torch.Generator().manual_seed(5)
    model, th, tp, v, x = _model_and_data(g)
    w0 = model.w_out.detach().clone()
    phi = model.features(th, tp, v)
    big_e = 10.0 * (x - (w0 * phi).sum(-1))  # |e| = 10 |Γ|: the context's gain is negative
    expected, info = lyapunov_update(w0, phi, x, None, lam=0.9, eta=1e-9)
    opt = LyapunovOptimizer(model.adaptable_parameters(), eta=1e-9, error="own")
    model.one_step_loss(x, th, tp, v).backward()
    opt.set_context(e=big_e)
    opt.step()
    torch.testing.assert_close(model.w_out.detach(), expected, rtol=1e-10, atol=1e-12)
    gamma, eps = info["gamma"].abs(), info["eps"].abs()
    assert bool((eps < 0.9 * gamma).all()) and bool((eps > 0.1 * gamma * (1 - 1e-6)).all())
    ctx_w, _ = lyapunov_update(w0, phi, x, x - big_e, lam=0.9, eta=1e-9)
    ctx_eps = (x - (ctx_w * phi).sum(-1)).abs()
    assert bool((ctx_eps > gamma).any())  # what "own" avoids
    with pytest.raises(ValueError, match="adaptation.error='mine' is invalid"):
        LyapunovOptimizer(model.adaptable_parameters(), error="mine")
