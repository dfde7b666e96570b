"""Offset-free MPC: the joint MLPs' output and input offsets and the disturbance estimators
(``disturbance=input|residual|none``, :mod:`nnmpc.estimation.disturbance`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from nnmpc.controller import Measurement
from nnmpc.estimation import InputDisturbance, noise_adaptive_gain
from nnmpc.estimation.input_offset import solve_input_offset
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.runner import CONF_DIR, prepare, run
from nnmpc.validation import ConfigError

F64 = torch.float64


def _model(inputs="paper+prev_voltage", target="increment", batch=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    m = JointMLPPredictor(target=target, dtype=F64, generator=g, inputs=inputs).expand(batch)
    with torch.no_grad():
        m.w_out.copy_(torch.randn(m.w_out.shape, generator=g, dtype=F64) * 0.3)
    th = torch.randn(batch, 4, generator=g, dtype=F64)
    tp = th - 0.1 * torch.randn(batch, 4, generator=g, dtype=F64)
    v = 24 * (2 * torch.rand(batch, 5, 4, generator=g, dtype=F64) - 1)
    vp = 24 * (2 * torch.rand(batch, 4, generator=g, dtype=F64) - 1)
    return m, g, th, tp, v, vp


def _kw(m, vp):
    return {"u_prev": vp} if m.uses_previous_input else {}


@pytest.mark.parametrize("target", ["angle", "increment"])
@pytest.mark.parametrize("inputs", ["paper", "paper+prev_voltage"])
def test_residual_offset_reproduces_the_last_transition(target, inputs):
    m, g, th, tp, v, vp = _model(inputs, target)
    th_next = th + 0.05 * torch.randn(3, 4, generator=g, dtype=F64)
    eps = m.target_of(th_next, th) - m.output(th, tp, v[:, 0], **_kw(m, vp))
    assert torch.allclose(m.step(th, tp, v[:, 0], **_kw(m, vp), offset=eps), th_next, atol=1e-12, rtol=0)
    assert torch.allclose(m.rollout(th, tp, v[:, :1], **_kw(m, vp), offset=eps)[:, 0], th_next, atol=1e-12, rtol=0)


@pytest.mark.parametrize("inputs", ["paper", "paper+prev_voltage"])
def test_input_offset_reproduces_the_last_transition(inputs):
    m, g, th, tp, v, vp = _model(inputs)
    true = torch.tensor([[3.0, -2.0, 5.0, -1.0]], dtype=F64).expand(3, -1)
    th_next = m.step(th, tp, v[:, 0], **_kw(m, vp), input_offset=true)
    est = solve_input_offset(m, th_next, th, tp, v[:, 0], vp if m.uses_previous_input else None, iterations=20,
                             bound=100.0)
    assert torch.allclose(m.step(th, tp, v[:, 0], **_kw(m, vp), input_offset=est), th_next, atol=1e-9, rtol=0)
    # and the offset is the one voltages plus v give, V(k−1) included
    shifted = m.rollout(th, tp, v + true[:, None], **({"u_prev": vp + true} if m.uses_previous_input else {}))
    assert torch.allclose(m.rollout(th, tp, v, **_kw(m, vp), input_offset=true), shifted, atol=1e-12, rtol=0)


def test_no_or_zero_offset_is_bit_identical():
    m, g, th, tp, v, vp = _model()
    ref = m.rollout(th, tp, v, u_prev=vp)
    ref_step = m.step(th, tp, v[:, 0], u_prev=vp)
    assert torch.equal(m.rollout(th, tp, v, u_prev=vp, offset=None, input_offset=None), ref)
    z = torch.zeros(3, 4, dtype=F64)
    assert torch.equal(m.rollout(th, tp, v, u_prev=vp, offset=z, input_offset=z), ref)
    assert torch.equal(m.step(th, tp, v[:, 0], u_prev=vp, offset=z, input_offset=z), ref_step)


def test_batched_offsets_equal_looped_and_repeat_problem_major():
    m, g, th, tp, v, vp = _model()
    d = 0.01 * torch.randn(3, 4, generator=g, dtype=F64)
    u = torch.randn(3, 4, generator=g, dtype=F64)
    out = m.rollout(th, tp, v, u_prev=vp, offset=d, input_offset=u)
    for b in range(3):
        one = m.expand(3)
        with torch.no_grad():
            one.w_out.copy_(m.w_out[b : b + 1].expand(3, -1, -1))
        ref = one.rollout(th[b : b + 1].expand(3, -1), tp[b : b + 1].expand(3, -1), v[b : b + 1].expand(3, -1, -1),
                          u_prev=vp[b : b + 1].expand(3, -1), offset=d[b : b + 1], input_offset=u[b : b + 1])
        assert torch.allclose(out[b], ref[0], atol=1e-13, rtol=0)
    # a multi-start batch of 2·3 rows takes row b's offset for rows 2b, 2b+1
    rep = m.rollout(th.repeat_interleave(2, 0), tp.repeat_interleave(2, 0), v.repeat_interleave(2, 0),
                    u_prev=vp.repeat_interleave(2, 0), offset=d, input_offset=u)
    assert torch.allclose(rep[::2], out, atol=1e-13, rtol=0) and torch.allclose(rep[1::2], out, atol=1e-13, rtol=0)
    with pytest.raises(ValueError, match="offset"):
        m.rollout(th, tp, v, u_prev=vp, offset=torch.zeros(2, 4, dtype=F64))


def test_gradient_in_voltages_matches_finite_differences_with_offsets():
    m, g, th, tp, v, vp = _model(batch=1)
    d = 0.02 * torch.randn(1, 4, generator=g, dtype=F64)
    u = torch.randn(1, 4, generator=g, dtype=F64)
    volts = v.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x: m.rollout(th, tp, x, u_prev=vp, offset=d, input_offset=u), (volts,), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize(("override", "key"), [
    ("disturbance.weights=both", "disturbance.weights"),
    ("disturbance.filter=1.0", "disturbance.filter"),
    ("disturbance.filter=-0.1", "disturbance.filter"),
    ("disturbance.noise_scale=0", "disturbance.noise_scale"),
    ("disturbance.noise_scale=-1.0", "disturbance.noise_scale"),
    ("disturbance.noise_scale=fast", "disturbance.noise_scale"),
    ("disturbance.window=2", "disturbance.window"),
])
def test_bad_config_values_name_the_key(override, key):
    """The estimator's constructor is the keys' one home; the runner's checks before a run
    (:func:`nnmpc.runner.prepare`) build it and report its error with the key."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[override])
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        prepare(cfg)


@pytest.mark.parametrize(("kw", "key"), [({"weights": "both"}, "weights"), ({"filter": 1.0}, "filter"),
                                         ({"noise_scale": 0.0}, "noise_scale"), ({"window": 2}, "window")])
def test_estimator_rejects_bad_values_naming_the_key(kw, key):
    with pytest.raises(ValueError, match=f"disturbance.{key}="):
        InputDisturbance(**kw)


def _controller(disturbance, weights="prior", model="learned", duration=4, extra=()):
    from hydra.utils import instantiate

    from nnmpc.robot import Plant
    from nnmpc.sim.build import build_controller

    weights = [f"disturbance.weights={weights}"] if disturbance != "none" else []
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=rectangle_static", f"scenario.duration={duration}",
                                           f"model={model}", f"disturbance={disturbance}", *weights,
                                           "logger.enabled=false", *extra])
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario)
    plant = Plant(robot, sample_time=cfg.sample_time, theta0=torch.tensor(list(scenario.theta0), dtype=F64))
    return build_controller(cfg, robot, [scenario], plant), plant


@pytest.mark.parametrize("disturbance", ["input", "residual"])
def test_controller_sets_the_offset_and_zeroes_it_on_a_missing_measurement(disturbance):
    ctrl, plant = _controller(disturbance, weights="posterior")
    which = 1 if disturbance == "input" else 0  # offsets() is (output, input)
    for _ in range(8):  # the noise-adaptive filter holds zero until 4 raw estimates exist
        step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
        plant.step(step.u)
    d = ctrl.disturbance.offsets()[which]
    assert ctrl.disturbance.offsets()[1 - which] is None
    assert d is not None and d.shape == (1, 4) and bool(torch.isfinite(d).all()) and float(d.abs().max()) > 0
    assert torch.equal((step.output_offset, step.input_offset)[which], d)  # the step reports what it carried
    step = ctrl.step(Measurement(plant.time, torch.full((1, 4), float("nan"), dtype=F64)))
    assert torch.equal(ctrl.disturbance.offsets()[which], torch.zeros(1, 4, dtype=F64))
    ctrl.reset()
    assert ctrl.offset is None and ctrl.disturbance.offsets() == (None, None)
    assert not hasattr(ctrl.model, "input_offset") and not hasattr(ctrl.model, "output_offset")  # the model holds none


@pytest.mark.parametrize("disturbance", ["input", "residual"])
def test_the_problem_carries_the_offsets_into_the_rollout(disturbance):
    """The MPC problem's offsets reach every one-step prediction of the NMPC's rollout: its
    prediction is the model's rollout with them, and differs from the one without."""
    from nnmpc.mpc.rollout import hold_plan

    ctrl, plant = _controller(disturbance, weights="posterior")
    for _ in range(8):
        step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
        plant.step(step.u)
    d, v = ctrl.disturbance.offsets()
    s = ctrl.state
    theta, theta_prev, u_prev = s.theta_1, s.theta_2, s.u_1
    desired = step.desired
    plan = step.solve.plan
    with torch.no_grad():
        carried = ctrl.objective.rollout(ctrl.task.problem(theta, theta_prev, u_prev, desired, None, d, v), plan)
        bare = ctrl.objective.rollout(ctrl.task.problem(theta, theta_prev, u_prev, desired, None), plan)
        kw = {"offset": d} if d is not None else {"input_offset": v}
        ref = ctrl.model.rollout(theta, theta_prev, hold_plan(plan, ctrl.horizon), u_prev=u_prev, **kw)
    assert torch.equal(carried.theta, ref)
    assert float((carried.theta - bare.theta).abs().max()) > 1e-9


def test_posterior_residual_reproduces_the_measurement_in_the_loop():
    # the raw estimate (no noise-adaptive gain) reproduces θ(k) exactly
    ctrl, plant = _controller("residual", weights="posterior", extra=("disturbance.noise_scale=null",))
    m = ctrl.model
    for _ in range(5):
        th_prev_hist = [ctrl.state.theta_1, ctrl.state.theta_2]
        v_last, v_before = ctrl.state.u_1, ctrl.state.u_2
        theta = plant.theta.clone()
        step = ctrl.step(Measurement(plant.time, theta))
        plant.step(step.u)
    th1, th2 = th_prev_hist
    vp = v_before if v_before is not None else torch.zeros(1, 4, dtype=F64)
    with torch.no_grad():
        again = m.step(th1, th2, v_last, u_prev=vp, offset=step.output_offset)  # adapted weights + this sample's offset
    assert torch.allclose(again, theta, atol=1e-12, rtol=0)


def test_oracle_ignores_the_option_explicitly(caplog):
    with caplog.at_level("WARNING"):
        ctrl, _ = _controller("input", model="oracle", duration=1)
    assert ctrl.disturbance.name == "none" and "ignored" in caplog.text


@pytest.mark.parametrize("disturbance", ["input", "residual"])
def test_short_mass_change_run_with_the_option_on(tmp_path, disturbance):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=paper_fig28", "scenario.duration=13",
                                           "scenario.mass_change.time=11.0", f"disturbance={disturbance}",
                                           "progress=false", f"run_dir={tmp_path}"])
    m = run(cfg)
    assert m["samples"] == 26 and m["settings"]["disturbance"] == disturbance
    assert json.loads((tmp_path / "metrics.json").read_text())["collisions"] == 0
    assert 0 <= m["tracking_rmse_m"] < 0.5 and np.isfinite(m["tracking_rmse_after_change_m"])


# ---------------------------------------------------------------- noise-adaptive gain
def _filter(W=8, q=1.0, beta=0.0):
    return InputDisturbance(noise_scale=q, window=W, filter=beta).attach(JointMLPPredictor(dtype=F64),
                                                                       torch.full((4,), 24.0, dtype=F64))


def _feed(est, ys, usable=None):
    out = []
    for k, y in enumerate(ys):
        est.update(y, torch.ones(y.shape[0], dtype=torch.bool) if usable is None else usable[k])
        out.append(est.offset.clone())
    return torch.stack(out)


def test_gain_is_about_one_for_a_clean_step():
    ctrl = _filter(W=8, q=1.0)
    level = torch.tensor([[0.5, -1.0, 2.0, 0.0]], dtype=F64)
    d = _feed(ctrl, [level] * 8)
    assert torch.allclose(d[-1], level, atol=1e-12, rtol=0)  # constant y: s = 0, K = 1
    step = level + torch.tensor([[5.0, -8.0, 3.0, 10.0]], dtype=F64)
    d = _feed(ctrl, [step])
    assert torch.allclose(d[0], step, atol=1e-12, rtol=0)  # follows the step within one sample
    assert torch.allclose(ctrl.gain, torch.ones(1, 4, dtype=F64), atol=1e-12, rtol=0)
    assert torch.allclose(_feed(ctrl, [step] * 3)[-1], step, atol=1e-12, rtol=0)


def test_gain_is_small_for_zero_mean_noise_and_held_over_a_fault():
    ctrl = _filter(W=10, q=1.0)
    g = torch.Generator().manual_seed(1)
    ys = [10.0 * torch.randn(1, 4, generator=g, dtype=F64) for _ in range(200)]
    d = _feed(ctrl, ys)[20:]
    y = torch.stack(ys)[20:]
    assert float(ctrl.gain.max()) < 0.05
    assert float(d.var(dim=0).max()) < 0.02 * float(y.var(dim=0).min())
    assert float(d[:, 0].abs().max()) < 5.0
    # a skipped sample applies zero but holds the filter (no NaN enters it)
    held, window = ctrl.state.clone(), ctrl.raw_window.clone()
    no = torch.zeros(1, dtype=torch.bool)
    ctrl.update(None, no)
    assert torch.equal(ctrl.offset, torch.zeros(1, 4, dtype=F64)) and torch.equal(ctrl.state, held)
    ctrl.update(torch.full((1, 4), float("nan"), dtype=F64), no)
    assert torch.equal(ctrl.state, held) and torch.equal(ctrl.raw_window, window)
    ctrl.reset()
    assert ctrl.offset is None and ctrl.state is None and ctrl.raw_window is None


def test_filter_starts_at_zero_and_beta_still_filters():
    ctrl = _filter(W=8, q=1.0)
    y = torch.full((1, 4), 3.0, dtype=F64)
    d = _feed(ctrl, [y] * 5)
    assert torch.equal(d[:3], torch.zeros(3, 1, 4, dtype=F64)) and torch.allclose(d[3], y, atol=1e-12, rtol=0)
    ctrl = _filter(W=8, q=1.0, beta=0.5)
    d = _feed(ctrl, [y] * 5)
    assert torch.allclose(d[3], 0.5 * y, atol=1e-12, rtol=0) and torch.allclose(d[4], 0.75 * y, atol=1e-12, rtol=0)


def test_noise_adaptive_gain_batched_equals_looped():
    g = torch.Generator().manual_seed(2)
    window = torch.randn(5, 9, 4, generator=g, dtype=F64) * torch.tensor([0.1, 1.0, 3.0, 10.0], dtype=F64)
    window[2, 4:] += 7.0  # a step in one problem
    window[4, :3] = float("nan")  # a robot with 6 estimates so far
    batched = noise_adaptive_gain(window, 1.5)
    assert batched.shape == (5, 4)
    for b in range(5):
        first = 3 if b == 4 else 0
        for j in range(4):
            diffs = sorted(abs(float(window[b, k + 1, j] - window[b, k, j])) for k in range(first, 8))
            s = 1.4826 * diffs[(len(diffs) - 1) // 2] / 2 ** 0.5  # the lower median, as torch.median
            assert abs(float(batched[b, j]) - 1.5**2 / (1.5**2 + s * s)) < 1e-12
        one = noise_adaptive_gain(window[b : b + 1], 1.5)
        assert torch.equal(one[0], batched[b])


def test_filter_update_batched_equals_looped():
    g = torch.Generator().manual_seed(3)
    scale = torch.tensor([[0.05], [2.0], [10.0]], dtype=F64)
    ys = [scale * torch.randn(3, 4, generator=g, dtype=F64) + (k >= 12) * 4.0 for k in range(30)]
    batched = _feed(_filter(W=8, q=1.0), ys)
    for b in range(3):
        looped = _feed(_filter(W=8, q=1.0), [y[b : b + 1] for y in ys])
        assert torch.allclose(looped[:, 0], batched[:, b], atol=1e-13, rtol=0)


def test_an_unusable_robot_holds_its_filter_and_leaves_the_others_alone():
    g = torch.Generator().manual_seed(4)
    ys = [torch.randn(3, 4, generator=g, dtype=F64) + 2.0 for _ in range(12)]
    usable = [torch.tensor([True, k % 3 != 0, True]) for k in range(12)]
    batched = _feed(_filter(W=8, q=1.0), ys, usable)
    for b in range(3):
        alone = _filter(W=8, q=1.0)
        for k, y in enumerate(ys):
            alone.update(y[b : b + 1], usable[k][b : b + 1])
            d = torch.zeros(4, dtype=F64) if alone.offset is None else alone.offset[0]  # None: no correction yet
            assert torch.allclose(d, batched[k, b], atol=1e-13, rtol=0)
    assert torch.equal(batched[3, 1], torch.zeros(4, dtype=F64))  # robot 1 unusable at k = 3: zero applied
