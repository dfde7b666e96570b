"""A key's rule, stated once (nnmpc.params): the same rule refuses a bad constructor argument and a
bad config value, each message naming the key, the value and what is allowed."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import pytest

from nnmpc.params import (
    ANGLES,
    above,
    block,
    check_fields,
    checked,
    defaults_of,
    ge,
    gt,
    int_ge,
    options_from,
    per_joint,
    problems,
    rules_of,
)
from nnmpc.runspec import RunSpec


class Term:
    @checked("cost.terms.x.")
    def __init__(self, weight: Annotated[float, ge(0)] = 1.0, d_min: Annotated[float, ge(0, "m")] = 0.0,
                 d_max: Annotated[float, above("d_min")] = 2.0, lam: Annotated[float, per_joint(gt(0))] = 0.5):
        self.weight = weight


@dataclass(frozen=True)
class Options:
    max_iter: Annotated[int, int_ge(0)] = 4
    reference: Annotated[dict, block(speed=gt(0, "m/s"))] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        check_fields(self, "solver.")


def test_a_constructor_refuses_every_bad_argument_in_one_message():
    with pytest.raises(ValueError) as info:
        Term(weight=-1, d_max=-3.0)
    assert str(info.value) == ("cost.terms.x.weight=-1 is invalid: allowed >= 0; "
                               "cost.terms.x.d_max=-3.0 is invalid: allowed > cost.terms.x.d_min=0.0")
    assert Term(weight=0.0).weight == 0.0


def test_non_finite_and_huge_numbers_say_why():
    assert problems(Term, {"weight": math.nan}) == ["weight=nan is invalid: allowed >= 0 (a finite number)"]
    assert problems(Term, {"weight": 1e300}) == ["weight=1e+300 is invalid: allowed >= 0 (a number of magnitude "
                                                 "<= 1e+100)"]
    assert problems(Term, {"weight": None}) == []  # null: the parameter's documented fallback


def test_per_joint_values_and_the_joint_count():
    assert problems(Term, {"lam": [0.5, 0.5]}, n_joints=2) == []
    assert problems(Term, {"lam": {"j1": 0.5, "j2": -1}}) == ["lam={'j1': 0.5, 'j2': -1} is invalid: allowed > 0"]
    assert problems(Term, {"lam": [0.5, 0.5, 0.5]}, "a.", n_joints=2) == [
        "a.lam=[0.5, 0.5, 0.5] is invalid: allowed a scalar or 2 values (one per joint of the robot)"]
    assert ANGLES.problem([0.0, 0.1], {}, n_joints=3) == "3 finite angles, rad (one per joint)"


def test_option_dataclasses_check_their_fields_and_blocks():
    with pytest.raises(ValueError, match=r"^solver.max_iter=-1 is invalid: allowed an integer >= 0$"):
        Options(max_iter=-1)
    with pytest.raises(ValueError, match=r"solver.reference.speed=0 is invalid: allowed > 0 m/s"):
        Options(reference={"speed": 0, "other": "x"})
    with pytest.raises(TypeError, match=r"unexpected keyword argument\(s\) \['maxiter'\]: allowed solver.max_iter"):
        options_from(Options, None, {"maxiter": 3}, "solver.")
    assert set(rules_of(Options)) == {"max_iter", "reference"} and defaults_of(Options)["max_iter"] == 4


def test_the_run_spec_comes_from_the_robot_and_states_the_horizons_once():
    class Robot:
        n_joints, u_max = 3, [1.0, 2.0, 3.0]

    spec = RunSpec.of(Robot(), 0.1, 10, 3)
    assert (spec.n_joints, spec.sample_time, spec.horizon, spec.control_horizon, spec.u_max) == (3, 0.1, 10, 3,
                                                                                                  (1.0, 2.0, 3.0))
    assert RunSpec.horizon_problems(5, 7) == ["mpc.control_horizon=7 is invalid: allowed an integer with "
                                              "1 <= N_C <= N_P (mpc.horizon=5)"]
    assert RunSpec.horizon_problems(0, 2) == ["mpc.horizon=0 is invalid: allowed an integer >= 1"]
    with pytest.raises(ValueError, match="sample_time=0.0 is invalid: allowed > 0 s"):
        RunSpec.of(Robot(), 0.0, 10, 3)
