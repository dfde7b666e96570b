"""Moving-object forecasters (docs/model.md#object-predictors, paper eq. [16])."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from nnmpc.predictors.moving_object import (
    ConstantAccelerationPredictor,
    ConstantVelocityPredictor,
    NNObjectPredictor,
    ObjectPredictor,
)
from nnmpc.scenarios.trajectories import paper_sphere_center

F64 = torch.float64


def _poly_motion(n_samples, order, seed=0, b=2, n_obj=3):
    """s(k) = c0 + c1 k (+ c2 k²): (K, B, n_obj, 3) and its coefficients."""
    g = torch.Generator().manual_seed(seed)
    c = torch.randn(order + 1, b, n_obj, 3, generator=g, dtype=F64) * torch.tensor(
        [1.0, 0.02, 0.001][: order + 1], dtype=F64
    ).view(-1, 1, 1, 1)
    k = torch.arange(n_samples, dtype=F64).view(-1, 1, 1, 1)
    return sum(c[i] * k**i for i in range(order + 1)), c


def _sphere(t):
    """The paper's moving obstacle [50]–[51] with τ = t − 10 (docs/model.md#eq-50)."""
    return paper_sphere_center(t)


@pytest.mark.parametrize(
    "cls, order",
    [
        (ConstantVelocityPredictor, 1),
        (ConstantAccelerationPredictor, 1),
        (ConstantAccelerationPredictor, 2),
    ],
)
def test_cv_ca_exact_on_their_motions(cls, order):
    traj, _ = _poly_motion(20, order)
    p = cls()
    for k in range(12):
        p.update(traj[k])
    f = p.forecast(6)
    assert f.shape == (2, 6, 3, 3)
    torch.testing.assert_close(f, traj[12:18].permute(1, 0, 2, 3), rtol=0, atol=1e-11)


def test_cv_is_not_exact_on_acceleration_and_warm_up():
    traj, _ = _poly_motion(10, 2)
    p = ConstantVelocityPredictor()
    with pytest.raises(RuntimeError, match="update"):
        p.forecast(3)
    p.update(traj[0])
    torch.testing.assert_close(p.forecast(2), traj[0].unsqueeze(1).expand(2, 2, 3, 3))  # stays put
    for k in range(1, 6):
        p.update(traj[k])
    v = traj[5] - traj[4]
    expected = torch.stack([traj[5] + j * v for j in (1, 2, 3)], 1)
    torch.testing.assert_close(p.forecast(3), expected, rtol=0, atol=1e-12)
    assert (p.forecast(3) - traj[6:9].permute(1, 0, 2, 3)).abs().max() > 1e-4
    ca = ConstantAccelerationPredictor()
    ca.update(traj[0])
    ca.update(traj[1])  # two samples: constant velocity
    torch.testing.assert_close(ca.forecast(1)[:, 0], 2 * traj[1] - traj[0])


def _representable_motion(p: NNObjectPredictor, n_samples=90, seed=5, b=2, n_obj=3):
    """Motion that the predictor's own features represent exactly.

    A teacher output layer W_t is fitted to a rich multi-sine motion, then the motion is generated
    autonomously by s(k+1) = s(k) + W_tᵀ φ(s(k), s(k−1), s(k−2)) with the predictor's hidden layer.
    """
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(n_samples, dtype=F64).view(-1, 1, 1, 1, 1)
    om = torch.rand(b, n_obj, 3, 3, generator=g, dtype=F64) * 0.6 + 0.1
    ph = torch.rand(b, n_obj, 3, 3, generator=g, dtype=F64) * 6.28
    rich = (0.03 * torch.sin(om * t + ph)).sum(-1)  # (K, B, n_obj, 3)
    hist = torch.stack([rich[2:-1], rich[1:-2], rich[:-3]], 3)
    phi = p.features(hist).permute(1, 2, 0, 3)
    y = (rich[3:] - rich[2:-1]).permute(1, 2, 0, 3)
    w_t = torch.linalg.lstsq(phi, y).solution  # (B, n_obj, 11, 3)
    traj = [rich[0], rich[1], rich[2]]
    for _ in range(n_samples - 3):
        h = torch.stack([traj[-1], traj[-2], traj[-3]], 2)
        traj.append(traj[-1] + (p.features(h).unsqueeze(-2) @ w_t).squeeze(-2))
    return torch.stack(traj), w_t


def test_least_squares_recovers_representable_motion():
    p = NNObjectPredictor(window=50, input_scale=0.05, bias_gain=1.0, ridge=0.0, min_pairs=20)
    traj, w_t = _representable_motion(p)
    k_end = 70  # 68 pairs seen: the window (50) has slid
    for k in range(k_end + 1):
        p.update(traj[k])
    assert p.n_pairs is not None and bool((p.n_pairs == 50).all())
    # the window's features are exciting, so the weights themselves are identified
    gram = p._phi.transpose(-1, -2) @ p._phi
    ev = torch.linalg.eigvalsh(gram)
    assert float((ev[..., 0] / ev[..., -1]).min()) > 1e-12
    torch.testing.assert_close(p.weights, w_t, rtol=0, atol=1e-6)
    f = p.forecast(5)
    torch.testing.assert_close(
        f, traj[k_end + 1 : k_end + 6].permute(1, 0, 2, 3), rtol=0, atol=1e-6
    )
    # and the constant-velocity fallback would be far off on this motion
    cv = ConstantVelocityPredictor()
    for k in range(k_end + 1):
        cv.update(traj[k])
    assert (cv.forecast(5) - traj[k_end + 1 : k_end + 6].permute(1, 0, 2, 3)).abs().max() > 1e-3


def test_window_cost_is_flat():
    p = NNObjectPredictor(window=40)
    t = torch.arange(400, dtype=F64) * 0.5
    traj = _sphere(t).view(-1, 1, 1, 3).expand(-1, 2, 3, 3).contiguous()
    flops, shapes = {}, {}
    for k in range(400):
        if k in (10, 60, 200, 399):
            with FlopCounterMode(display=False) as fc:
                p.update(traj[k])
                p.forecast(5)
            flops[k] = fc.get_total_flops()
            shapes[k] = (tuple(p._phi.shape), tuple(p._y.shape), p.last_fit_rows)
        else:
            p.update(traj[k])
    assert len(set(flops.values())) == 1 and flops[10] > 0, flops
    assert set(shapes.values()) == {((2, 3, 40, 11), (2, 3, 40, 3), 40)}
    assert bool((p.n_pairs == 40).all())


def test_fallback_to_constant_velocity_before_min_pairs():
    t = torch.arange(60, dtype=F64) * 0.5
    traj = _sphere(t).view(-1, 1, 1, 3)
    p = NNObjectPredictor(min_pairs=25)
    cv = ConstantVelocityPredictor()
    for k in range(60):
        p.update(traj[k])
        cv.update(traj[k])
        pairs = max(k - 2, 0)
        assert int(p.n_pairs[0, 0]) == pairs
        if pairs < 25:
            torch.testing.assert_close(p.forecast(5), cv.forecast(5), rtol=0, atol=0)
        else:
            assert not torch.allclose(p.forecast(5), cv.forecast(5), rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="min_pairs"):
        NNObjectPredictor(window=10, min_pairs=11)


def test_nn_beats_constant_velocity_on_paper_sphere():
    t = torch.arange(206, dtype=F64) * 0.5
    traj = _sphere(t).view(-1, 1, 1, 3)
    errs = {}
    for name, p in (("nn", NNObjectPredictor()), ("cv", ConstantVelocityPredictor())):
        e = []
        for k in range(200):
            p.update(traj[k])
            if k >= 120:
                e.append(
                    float((p.forecast(5)[0, :, 0] - traj[k + 1 : k + 6, 0, 0]).norm(dim=-1).max())
                )
        errs[name] = sorted(e)[len(e) // 2]
    assert errs["nn"] < 0.5 * errs["cv"], errs


@pytest.mark.parametrize(
    "cls", [NNObjectPredictor, ConstantVelocityPredictor, ConstantAccelerationPredictor]
)
def test_batched_equals_separate(cls):
    g = torch.Generator().manual_seed(5)
    t = torch.arange(80, dtype=F64).view(-1, 1, 1, 1) * 0.5
    om = torch.rand(2, 3, 3, generator=g, dtype=F64) * 0.2
    traj = 0.4 * torch.sin(om * t + torch.rand(2, 3, 3, generator=g, dtype=F64))
    joint = cls()
    singles = [[cls() for _ in range(3)] for _ in range(2)]
    for k in range(80):
        joint.update(traj[k])
        for b in range(2):
            for o in range(3):
                singles[b][o].update(traj[k, b : b + 1, o : o + 1])
    f = joint.forecast(5)
    for b in range(2):
        for o in range(3):
            torch.testing.assert_close(
                f[b : b + 1, :, o : o + 1], singles[b][o].forecast(5), rtol=1e-9, atol=1e-12
            )


def test_missing_measurements_coast():
    traj, _ = _poly_motion(30, 1, b=1, n_obj=2)
    cv = ConstantVelocityPredictor()
    for k in range(10):
        cv.update(traj[k])
    missing = traj[10].clone()
    missing[0, 1] = float("nan")  # object 1 not seen
    cv.update(missing)
    assert bool(torch.isfinite(cv.history).all())
    torch.testing.assert_close(cv.history[0, 1, 0], traj[10, 0, 1], rtol=0, atol=1e-12)  # coasted
    assert cv.measured[0].tolist()[1][0] is False and cv.measured[0, 0, 0]
    torch.testing.assert_close(cv.forecast(3), traj[11:14].permute(1, 0, 2, 3), rtol=0, atol=1e-11)

    # the NN adds no training pair that involves a coasted position
    t = torch.arange(60, dtype=F64) * 0.5
    sph = _sphere(t).view(-1, 1, 1, 3).expand(-1, 1, 2, 3).clone()
    p = NNObjectPredictor(min_pairs=10)
    for k in range(40):
        p.update(sph[k])
    before = p.n_pairs.clone()
    gap = sph[40].clone()
    gap[0, 0] = float("nan")
    p.update(gap)
    for k in range(41, 45):
        p.update(sph[k])
    # object 1: 5 new pairs; object 0: the pairs whose 4 samples include sample 40 are dropped
    assert (p.n_pairs - before).tolist() == [[1, 5]]
    assert bool(torch.isfinite(p.forecast(5)).all())
    err = (p.forecast(5)[0, :, 0] - sph[45:50, 0, 0]).norm(dim=-1).max()
    assert float(err) < 0.01


def test_unseen_object_forecasts_nan_and_shape_errors():
    p = ConstantVelocityPredictor()
    first = torch.zeros(1, 2, 3, dtype=F64)
    first[0, 1] = float("nan")
    p.update(first)
    f = p.forecast(2)
    assert bool(torch.isfinite(f[:, :, 0]).all()) and bool(torch.isnan(f[:, :, 1]).all())
    p.update(torch.ones(1, 2, 3, dtype=F64))  # object 1 seen now: one sample, stays put
    torch.testing.assert_close(p.forecast(1)[0, 0, 1], torch.ones(3, dtype=F64))
    with pytest.raises(ValueError, match="batch"):
        p.update(torch.zeros(2, 2, 3))
    with pytest.raises(ValueError, match="positions"):
        p.update(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="horizon"):
        p.forecast(-1)
    assert p.forecast(0).shape == (1, 0, 2, 3)
    p.reset()
    assert p.batch_shape is None
    p.update(torch.zeros(2, 2, 3))
    assert p.batch_shape == (2, 2)
    assert isinstance(p, ObjectPredictor)


def test_nn_reset_and_float32_input():
    p = NNObjectPredictor(window=20, min_pairs=5)
    t = torch.arange(30, dtype=F64) * 0.5
    traj = _sphere(t).view(-1, 1, 1, 3).float()
    for k in range(30):
        p.update(traj[k])
    assert p.forecast(3).dtype == F64
    p.reset()
    assert p.weights is None and p.n_pairs is None and p.batch_shape is None
