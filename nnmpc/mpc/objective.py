"""The NMPC objective as the solvers see it, and what every solver returns.

:class:`MPCObjective` = :class:`~nnmpc.mpc.rollout.HorizonRollout` +
:class:`~nnmpc.mpc.costs.MPCCost`: a plan of inputs u (B, N_C, n) → cost J (B,) of eq. [4] plus
penalties (docs/model.md#nmpc). Solvers only call it; they never look at the model, the kinematics or the
cost terms.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from nnmpc.mpc.costs import MPCCost
from nnmpc.mpc.rollout import HorizonRollout, MPCProblem, Prediction
from nnmpc.predictors.base import JointPredictionModel
from nnmpc.robot.kinematics import SerialChainKinematics

__all__ = ["Evaluation", "MPCObjective", "SolveResult", "fallback_plan", "shift_plan"]


@dataclass
class Evaluation:
    """Objective at a batch of plans: ``total`` (B,), ``terms`` {name: (B, N_P)}, ``prediction``."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor]
    prediction: Prediction


class MPCObjective(nn.Module):
    """J(plan) for B independent NMPC problems.

    Args:
        model: joint prediction model (:class:`JointPredictionModel`).
        kinematics: the arm's kinematics.
        cost: the cost (:class:`nnmpc.mpc.costs.MPCCost`, bound to the robot).
        horizon: N_P (the robot's, :class:`~nnmpc.runspec.RunSpec`; the paper's arm: 5).
        control_horizon: N_C, 1 ≤ N_C ≤ N_P (the paper's arm: 2).
    """

    def __init__(
        self,
        model: JointPredictionModel,
        kinematics: SerialChainKinematics,
        cost: MPCCost,
        horizon: int,
        control_horizon: int,
    ):
        super().__init__()
        self.rollout = HorizonRollout(model, kinematics, horizon, control_horizon)
        self.cost = cost

    @property
    def horizon(self) -> int:
        return self.rollout.horizon

    @property
    def control_horizon(self) -> int:
        return self.rollout.control_horizon

    @property
    def n_joints(self) -> int:
        return self.rollout.n_joints

    @property
    def model(self) -> JointPredictionModel:
        return self.rollout.model

    def forward(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """Evaluate ``plan`` (B, N_C, n) of inputs u for ``problem`` (B problems)."""
        prediction = self.rollout(problem, plan)
        total, terms = self.cost(prediction)
        return Evaluation(total, terms, prediction)

    def second_order(self, problem: MPCProblem, plan: torch.Tensor, plan_tangent: torch.Tensor
                     ) -> tuple[Evaluation, torch.Tensor, torch.Tensor]:
        """The evaluation of ``plan`` (B, N_C, n) with the exact gradient (B, d) and the
        Gauss–Newton Hessian (B, d, d) of J in the decision variables z, given
        ``plan_tangent`` = ∂plan/∂z (B or 1, N_C, n, d); forward mode, no autograd
        (:meth:`HorizonRollout.jet`, :meth:`MPCCost.second_order`)."""
        prediction, jet = self.rollout.jet(problem, plan, plan_tangent)
        total, terms, grad, hess = self.cost.second_order(prediction, jet)
        return Evaluation(total, terms, prediction), grad, hess


@dataclass
class SolveResult:
    """What a solver returns for B problems (every solver alike).

    Attributes:
        u: u_0 (B, n), the input to apply now (V or N m); always finite and within ±u_max.
        plan: (B, N_C, n), the whole solved plan (pass it back as ``previous_plan``).
        prediction: the predicted horizon of ``plan`` (detached :class:`Prediction`).
        cost: J (B,) at ``plan``.
        terms: per-term cost {name: (B, N_P)} at ``plan`` (weighted, unreduced).
        iterations: (B,) optimizer iterations spent on each problem.
        evaluations: number of (batched) objective evaluations with gradient.
        solve_time: wall-clock seconds of the whole call.
        converged: (B,) the tolerance was met before the iteration cap.
        fallback: (B,) the solve failed (non-finite cost or plan) and ``plan`` is the shifted
            previous plan (sanitised), or zero input without one.
        status: ``"ok"`` (all converged), ``"max_iter"`` (some hit the cap), ``"fallback"``
            (some fell back).
        method: solver name.
    """

    u: torch.Tensor
    plan: torch.Tensor
    prediction: Prediction
    cost: torch.Tensor
    terms: dict[str, torch.Tensor]
    iterations: torch.Tensor
    evaluations: int
    solve_time: float
    converged: torch.Tensor
    fallback: torch.Tensor
    status: str
    method: str

    @property
    def breakdown(self) -> dict[str, torch.Tensor]:
        """Per-term cost summed over the horizon {name: (B,)}, for logging."""
        return {k: v.sum(-1) for k, v in self.terms.items()}

    def clone(self) -> SolveResult:
        """A copy with every tensor cloned (e.g. out of ``torch.inference_mode``)."""
        pred = Prediction(*(getattr(self.prediction, f.name).clone() for f in fields(Prediction)))
        return SolveResult(
            self.u.clone(), self.plan.clone(), pred, self.cost.clone(), {k: v.clone() for k, v in self.terms.items()},
            self.iterations.clone(), self.evaluations, self.solve_time, self.converged.clone(), self.fallback.clone(),
            self.status, self.method,
        )


def shift_plan(plan: torch.Tensor) -> torch.Tensor:
    """Warm start: the previous plan shifted by one sample, last input repeated (B, N_C, n)."""
    if plan.shape[1] == 1:
        return plan.clone()
    return torch.cat([plan[:, 1:], plan[:, -1:]], 1)


def fallback_plan(
    previous_plan: torch.Tensor | None,
    shape: tuple[int, int, int],
    u_max: float | torch.Tensor,
    dtype: torch.dtype,
    device: torch.device | None = None,
) -> torch.Tensor:
    """The shifted previous plan made safe: NaN → 0, ±inf and anything beyond → ±u_max
    (``u_max`` one bound or one per joint, (n,)).

    Zero input when there is no previous plan (or its shape does not match ``shape``)."""
    if previous_plan is None or tuple(previous_plan.shape) != tuple(shape):
        return torch.zeros(shape, dtype=dtype, device=device)
    p = shift_plan(previous_plan.detach().to(dtype=dtype, device=device))
    bound = torch.as_tensor(u_max, dtype=dtype, device=device)
    p = torch.where(torch.isnan(p), torch.zeros_like(p), p)
    return torch.maximum(torch.minimum(p, bound), -bound)
