"""What every NMPC solver shares (docs/model.md#nmpc): warm start, multi-start, fallback, timing, result.

A solver is one class: :class:`Solver` turns ``solve(problem, previous_plan)`` into a call of its
:meth:`Solver.optimize` on R = B·S rows (B problems × S starts) of decision vectors z (R, d),
d = N_C·n, and packs a :class:`~nnmpc.mpc.objective.SolveResult`. Subclasses only implement
``optimize`` (and, for another parametrisation of the input, :meth:`Solver.to_plan` /
:meth:`Solver.from_plan`).

The decision variable is the actuator input u (volts for the DC-motor arm, N m for a torque arm)
with per-joint bounds |u_i| ≤ u_max,i (constraint [5]). By default z = u / u_max ∈ [−1, 1]^d (the
box); :class:`SquashedSolver` uses u = u_max·tanh(z) (or sin) on unconstrained z instead.

Warm start: the previous solution shifted by one sample
(:func:`~nnmpc.mpc.objective.fallback_plan`: NaN → 0, beyond ±u_max clipped). Multi-start
(``multi_start`` = S): start 0 is the warm start, start 1 zero input, starts ≥ 2 random (seeded,
the same for every problem); rows are problem-major (b·S + s) and each problem keeps its best
start. A problem whose result is non-finite, or outside the bounds, falls back to the shifted
previous plan.

Models must accept batches that are multiples of B, problem-major (see
:mod:`nnmpc.predictors.base`), so a batched solve equals B separate solves.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Annotated

import torch
from torch import nn

from nnmpc.mpc.objective import Evaluation, MPCObjective, SolveResult, fallback_plan
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.params import checked, int_ge, interval, one_of

__all__ = ["DECISION_RTOL", "Optimum", "Solver", "SquashedSolver", "decision_tolerance", "finite_rows", "first_best",
           "per_joint_bound"]

log = logging.getLogger(__name__)


#: relative cost difference below which a solver's decisions treat two costs as equal. Costs
#: carry round-off of about 1e-15 relative, and a last-bit difference in a matrix product (another
#: BLAS, another row count) moves them by about as much; decisions taken on such differences (accept
#: a step that lowers J by round-off, take one of two equal candidates or starts) would turn
#: last-bit noise into a different iterate. With this margin they differ by round-off only.
DECISION_RTOL = 1e-11


def decision_tolerance(f: torch.Tensor) -> torch.Tensor:
    """The cost margin DECISION_RTOL·(1 + |f|) (same shape as f; 0 where f is not finite, so
    that ``f − margin`` stays +inf for rows not evaluated yet)."""
    return torch.where(torch.isfinite(f), DECISION_RTOL * (1.0 + f.abs()), 0.0)


def first_best(values: torch.Tensor, margin: torch.Tensor) -> torch.Tensor:
    """Index (R,) of the first entry of each row of ``values`` (R, K) within ``margin`` (R,) of the
    row's minimum: ties and near-ties (round-off) go to the lowest index, deterministically.
    Non-finite values count as +inf; a row without a finite value gives 0."""
    v = torch.where(torch.isnan(values), math.inf, values)
    low = v.amin(-1, keepdim=True)
    within = v <= low + margin.unsqueeze(-1)
    return within.to(torch.uint8).argmax(-1)


def finite_rows(x: torch.Tensor) -> torch.Tensor:
    """(R, ...) → (R,) bool: every entry of the row is finite."""
    return torch.isfinite(x).flatten(1).all(-1)


def per_joint_bound(u_max: float | torch.Tensor, n_joints: int, key: str = "solver.u_max") -> torch.Tensor:
    """u_max as a float64 (n,) tensor of finite values > 0 (a scalar is broadcast)."""
    u = torch.as_tensor(u_max, dtype=torch.float64).reshape(-1)
    if u.numel() == 1:
        u = u.expand(n_joints)
    if u.numel() != n_joints or not bool((torch.isfinite(u) & (u > 0)).all()):
        raise ValueError(f"{key}={u.tolist()} is invalid: allowed {n_joints} finite bounds > 0 (one per joint)")
    return u.clone()


@dataclass
class Optimum:
    """What :meth:`Solver.optimize` returns for R rows: z (R, d), f (R,) (the objective at z;
    non-finite where the row failed), iterations (R,) long, converged (R,) bool, and optionally
    the :class:`Evaluation` at ``to_plan(z)`` (then the result needs no final evaluation)."""

    z: torch.Tensor
    f: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor
    evaluation: Evaluation | None = None


class Solver(nn.Module):
    """Base class of the NMPC solvers.

    Args:
        objective: the NMPC objective (model + kinematics + cost; N_P, N_C).
        u_max: input bound per joint (n,) or one value (V for DC motors, N m for torques).
        multi_start: number of starts S solved as one batch (1: the warm start only).
        seed: RNG seed of the random starts (S ≥ 3).
        dtype: dtype of the decision variables and of the problem tensors.
    """

    #: name in :attr:`SolveResult.method` and logs
    name = "solver"
    #: run the solve under ``torch.inference_mode`` (optimizers that need no autograd: less
    #: per-op overhead); the result's tensors are copied out of it
    inference_mode = False
    u_max: torch.Tensor

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor,
                 multi_start: Annotated[int, int_ge(1)] = 1, seed: int = 0, dtype: torch.dtype = torch.float64):
        super().__init__()
        self.objective = objective
        self.multi_start = int(multi_start)
        self.seed = int(seed)
        self.dtype = dtype
        self.register_buffer("u_max", per_joint_bound(u_max, objective.n_joints).to(dtype), persistent=False)

    # ------------------------------------------------------------------ shapes and parametrisation
    @property
    def n_decision(self) -> int:
        """d = N_C·n."""
        return self.objective.control_horizon * self.objective.n_joints

    def plan_shape(self, batch: int) -> tuple[int, int, int]:
        return batch, self.objective.control_horizon, self.objective.n_joints

    def to_plan(self, z: torch.Tensor) -> torch.Tensor:
        """Inputs (R, N_C, n) of decision vectors z (R, d): u = u_max·clip(z, −1, 1)."""
        return self.u_max * z.view(self.plan_shape(z.shape[0])).clamp(-1.0, 1.0)

    def from_plan(self, plan: torch.Tensor) -> torch.Tensor:
        """Decision vectors z (R, d) of inputs (R, N_C, n) within the bounds (inverse of to_plan)."""
        return (plan / self.u_max).clamp(-1.0, 1.0).flatten(1)

    def starts(self, warm: torch.Tensor) -> torch.Tensor:
        """z (B·S, d) of every start, problem-major; ``warm`` (B, N_C, n) already sanitised."""
        z0 = self.from_plan(warm)
        s = self.multi_start
        if s == 1:
            return z0
        batch, d = z0.shape
        starts = [z0, self.from_plan(torch.zeros_like(warm))]
        if s > 2:
            gen = torch.Generator().manual_seed(self.seed)
            # the same random starts for every problem, so a batch solves like B single calls
            rnd = 2 * torch.rand(s - 2, 1, *warm.shape[1:], generator=gen, dtype=torch.float64) - 1
            rnd = rnd.to(dtype=warm.dtype, device=warm.device) * self.u_max
            starts += [self.from_plan(r).expand(batch, d) for r in rnd]
        return torch.stack(starts[:s], 1).reshape(batch * s, d)

    # ------------------------------------------------------------------ the optimizer
    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        """Minimise the objective of R rows from starts z0 (R, d); add the number of batched
        objective evaluations to ``counter[0]``."""
        raise NotImplementedError

    def final_evaluation(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """The objective at the solved plan (B, N_C, n), without gradient (for the result)."""
        with torch.no_grad():
            return self.objective(problem, plan)

    # ------------------------------------------------------------------ public API
    def solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None = None) -> SolveResult:
        """Solve B problems; ``previous_plan`` (B, N_C, n) is the last call's ``result.plan``
        (shifted here). Never returns an input outside ±u_max or a non-finite one."""
        if not self.inference_mode:
            return self._solve(problem, previous_plan)
        with torch.inference_mode():
            result = self._solve(problem, previous_plan)
        return result.clone()

    def _solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None) -> SolveResult:
        start = time.perf_counter()
        problem = problem.to(dtype=self.dtype)
        batch = problem.batch_size
        shape = self.plan_shape(batch)
        warm = fallback_plan(previous_plan, shape, self.u_max, self.dtype, problem.theta.device)
        s = self.multi_start
        rows = problem.repeat_interleave(s) if s > 1 else problem
        counter = [0]
        opt = self.optimize(rows, self.starts(warm), counter)
        z, iterations, converged, evaluation = opt.z, opt.iterations, opt.converged, opt.evaluation
        if s > 1:
            fs = torch.where(torch.isfinite(opt.f), opt.f, torch.full_like(opt.f, math.inf)).view(batch, s)
            margin = decision_tolerance(fs.amin(1))
            best = first_best(fs, margin) + torch.arange(batch, device=fs.device) * s
            z, iterations, converged = z[best], iterations.view(batch, s).sum(1), converged[best]
            if evaluation is not None:
                evaluation = Evaluation(evaluation.total[best], {k: v[best] for k, v in evaluation.terms.items()},
                                        evaluation.prediction.select(best))
        with torch.no_grad():
            plan = self.to_plan(z)
        return self._result(problem, plan, previous_plan, iterations, converged, counter[0], start, evaluation)

    def evaluate(self, problem: MPCProblem, plan: torch.Tensor) -> Evaluation:
        """The objective at ``plan`` (B, N_C, n), without gradient."""
        with torch.no_grad():
            return self.objective(problem.to(dtype=self.dtype), plan.to(self.dtype))

    def _result(self, problem: MPCProblem, plan: torch.Tensor, previous_plan: torch.Tensor | None,
                iterations: torch.Tensor, converged: torch.Tensor, evaluations: int, start: float,
                evaluation: Evaluation | None = None) -> SolveResult:
        """Evaluate the plan once more (unless ``evaluation``, the optimizer's evaluation of it,
        is given), apply the fallback where the plan or its cost is not finite or the plan
        leaves the bounds, and pack the result."""
        fb = fallback_plan(previous_plan, tuple(plan.shape), self.u_max, plan.dtype, plan.device)  # type: ignore[arg-type]
        with torch.no_grad():
            bad = ~finite_rows(plan) | (plan.abs() > self.u_max).flatten(1).any(-1)
            if evaluation is None or bool(bad.any()):
                plan = torch.where(bad[:, None, None], fb, plan)
                ev = self.final_evaluation(problem, plan)
            else:
                ev = evaluation
            bad_cost = ~torch.isfinite(ev.total)
            if bool(bad_cost.any()):
                plan = torch.where(bad_cost[:, None, None], fb, plan)
                ev = self.final_evaluation(problem, plan)
            fallback = bad | bad_cost
        n_fb = int(fallback.sum())
        if n_fb:
            log.warning("%s: %d of %d problems fell back to the shifted previous plan", self.name, n_fb, plan.shape[0])
            status = "fallback"
        else:
            status = "ok" if bool(converged.all()) else "max_iter"
        return SolveResult(
            u=plan[:, 0].clone(), plan=plan, prediction=ev.prediction.detach(), cost=ev.total.detach(),
            terms={k: v.detach() for k, v in ev.terms.items()}, iterations=iterations, evaluations=evaluations,
            solve_time=time.perf_counter() - start, converged=converged & ~fallback, fallback=fallback,
            status=status, method=self.name,
        )


class SquashedSolver(Solver):
    """A solver on unconstrained z with u = u_max·tanh(z) (or u_max·sin(z)): bounded by
    construction. A bound-active optimum sits at |z| → ∞, where the gradient vanishes like
    1 − tanh², so these solvers stall near the bounds when the motors saturate (see
    ``benchmarks/solver.py``).

    Args (besides :class:`Solver`'s):
        squash: ``"tanh"`` or ``"sin"``.
        warm_limit: |u| / u_max cap of the starts (keeps dz/du finite), in (0, 1).
    """

    @checked("solver.")
    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 1, seed: int = 0,
                 dtype: torch.dtype = torch.float64, squash: Annotated[str, one_of("tanh", "sin")] = "tanh",
                 warm_limit: Annotated[float, interval(0, 1, "(0, 1)")] = 0.99):
        super().__init__(objective, u_max, multi_start, seed, dtype)
        self.squash, self.warm_limit = squash, float(warm_limit)

    def to_plan(self, z: torch.Tensor) -> torch.Tensor:
        z = z.view(self.plan_shape(z.shape[0]))
        return self.u_max * (torch.tanh(z) if self.squash == "tanh" else torch.sin(z))

    def from_plan(self, plan: torch.Tensor) -> torch.Tensor:
        r = (plan / self.u_max).clamp(-self.warm_limit, self.warm_limit).flatten(1)
        return torch.atanh(r) if self.squash == "tanh" else torch.asin(r)
