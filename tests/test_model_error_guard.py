"""The model-error guard (issue 20, docs/model.md#model-error-guard): trips on the measured
prediction error, freezes the adaptation, limits the plan's change, logs, and releases."""

from __future__ import annotations

import math

import pytest
import torch

from nnmpc.controller import ControllerState, GuardContext, Measurement, ModelErrorGuard
from nnmpc.mpc.objective import SolveResult
from nnmpc.mpc.rollout import Prediction

F64 = torch.float64
U_MAX = torch.tensor([2.0, 4.0], dtype=F64)


def _result(plan: torch.Tensor) -> SolveResult:
    b = plan.shape[0]
    pred = Prediction(*(torch.zeros(b, 1) for _ in range(7)))
    z = torch.zeros(b, dtype=F64)
    no = torch.zeros(b, dtype=torch.bool)
    return SolveResult(plan[:, 0].clone(), plan.clone(), pred, z, {}, z.long(), 1, 0.0, ~no, no, "ok", "test")


def _ctx(k: int, error: torch.Tensor, state: ControllerState) -> GuardContext:
    return GuardContext(k, torch.zeros_like(error), error, torch.zeros(error.shape[0], dtype=torch.bool), state,
                        [], U_MAX)


def test_trips_on_the_window_mean_freezes_and_releases_with_hysteresis():
    guard = ModelErrorGuard(bound=0.1, window=3, release=0.5, radius=0.1)
    state = ControllerState()
    # robot 0: errors 0.05, 0.2, 0.2 -> means 0.05, 0.125 (trips at k=1), 0.15; robot 1 stays small
    errors = [0.05, 0.2, 0.2, 0.01, 0.01, 0.01, 0.01]
    trips, releases, frozen = [], [], []
    for k, e0 in enumerate(errors):
        err = torch.tensor([[e0, -e0 / 2], [0.001, 0.0]], dtype=F64)
        ctx = _ctx(k, err, state)
        guard.check(ctx)
        trips += [(k, b) for b, text in ctx.events if text.startswith("model-error guard on")]
        releases += [(k, b) for b, text in ctx.events if text.startswith("model-error guard off")]
        frozen.append(state.frozen.tolist())
    assert trips == [(1, 0)]
    # means after k=3: (0.2+0.2+0.01)/3=0.137, k=4: 0.073, k=5: 0.01 < 0.05 -> releases at k=5
    assert releases == [(5, 0)]
    assert frozen[0] == [False, False] and all(f == [True, False] for f in frozen[1:5]) and frozen[5] == [False, False]
    assert guard.samples_tripped.tolist() == [4, 0]


def test_unlearned_samples_do_not_enter_the_window():
    guard = ModelErrorGuard(bound=0.1, window=2)
    state = ControllerState()
    guard.check(_ctx(0, torch.full((1, 2), math.nan, dtype=F64), state))
    assert bool(torch.isnan(guard.level()).all()) and not bool(guard.tripped.any())
    guard.check(_ctx(1, torch.tensor([[0.3, 0.0]], dtype=F64), state))
    guard.check(_ctx(2, torch.full((1, 2), math.nan, dtype=F64), state))  # a held sample: the level stays
    assert float(guard.level()[0]) == pytest.approx(0.3) and bool(guard.tripped[0])


def test_limit_projects_only_the_tripped_robots_plans_onto_the_trust_region():
    guard = ModelErrorGuard(bound=0.1, window=1, radius=0.1)
    state = ControllerState()
    state.plan = torch.zeros(2, 3, 2, dtype=F64)
    state.plan[:, 1:] = 1.0  # the shifted last plan is (1, 1, 1) per input
    ctx = _ctx(0, torch.tensor([[0.5, 0.0], [0.0, 0.0]], dtype=F64), state)
    guard.check(ctx)
    wild = torch.tensor([[[-2.0, 4.0], [2.0, -4.0], [1.05, 1.0]]], dtype=F64).repeat(2, 1, 1)
    out = guard.limit(ctx, _result(wild))
    expected = torch.tensor([[0.8, 1.4], [1.2, 0.6], [1.05, 1.0]], dtype=F64)  # centre 1 ± 0.1 u_max
    assert torch.allclose(out.plan[0], expected, atol=1e-15, rtol=0)
    assert torch.equal(out.plan[1], wild[1]) and torch.equal(out.u, out.plan[:, 0])


@pytest.mark.parametrize("kw, key", [({"bound": 0.0}, "bound"), ({"bound": math.inf}, "bound"),
                                     ({"window": 0}, "window"), ({"window": 1.5}, "window"),
                                     ({"release": 0.0}, "release"), ({"release": 1.5}, "release"),
                                     ({"radius": -1.0}, "radius")])
def test_bad_settings_are_refused_with_the_key(kw, key):
    with pytest.raises(ValueError, match=f"guard.{key}="):
        ModelErrorGuard(**kw)


def test_in_the_loop_a_wrong_model_trips_the_guard_and_its_estimate_keeps_running():
    """The paper's arm with its model's output layers scrambled: the guard trips, freezes the
    adaptation (the weights stop changing) and logs it; the frozen robot's error stays measured."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from nnmpc.robot import Plant
    from nnmpc.runner import CONF_DIR
    from nnmpc.sim.build import build_controller

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["scenario=rectangle_static", "scenario.duration=4", "guard=model_error",
                                           "logger.enabled=false", "progress=false",
                                           "guard.bound=0.005", "guard.window=2"])
    robot = instantiate(cfg.robot)
    scenario = instantiate(cfg.scenario)
    plant = Plant(robot, sample_time=cfg.sample_time, batch_size=1,
                  theta0=torch.tensor(list(scenario.theta0), dtype=F64))
    ctrl = build_controller(cfg, robot, [scenario], plant)
    assert isinstance(ctrl.guard, ModelErrorGuard)
    with torch.no_grad():
        w = ctrl.model.w_out
        w.add_(0.5 * w.abs().mean() * torch.randn(w.shape, generator=torch.Generator().manual_seed(0), dtype=w.dtype))
    events, weights = [], []
    for _ in range(6):
        step = ctrl.step(Measurement(plant.time, plant.theta.clone()))
        events += [e for _, e in step.events]
        weights.append(ctrl.model.w_out.detach().clone())
        plant.step(step.u)
    on = [i for i, e in enumerate(events) if e.startswith("model-error guard on")]
    assert on, events
    assert bool(ctrl.guard.tripped[0]) and torch.equal(weights[-1], weights[-2])
    assert math.isfinite(float(ctrl.guard.errors[0, -1]))
    ctrl.reset()  # a new run: the guard forgets its trip with the controller's state
    assert ctrl.guard.tripped is None and ctrl.state.frozen is None
