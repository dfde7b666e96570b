"""Model predictive path integral control (MPPI) as a sampling peer of pgn (``solver=mppi``).

The same learned model and the same cost as the Gauss–Newton solvers: MPPI samples K perturbed
plans around a mean plan for each of the R rows (problems × starts), evaluates all R·K plans in one
batched call of :class:`~nnmpc.mpc.objective.MPCObjective` (the whole-plan cost J over N_P, the last
input held beyond N_C), and moves the mean to the softmax-weighted average of the samples
(Williams et al. 2017, *Information theoretic MPC for model-based reinforcement learning*, Alg. 2):

    ε_k ~ N(0, σ² I),  x_k = clip(x + ε_k, −1, 1),  w_k = exp(−(J(x_k) − min_j J(x_j)) / λ) / Σ_j …,
    x ← Σ_k w_k x_k

on x = u / u_max ∈ [−1, 1]^d, d = N_C·n (the bound [5]: every sample is clipped onto the box, so the
mean, a convex combination of samples, stays in it). σ (``noise``, in x units: a fraction of u_max)
shrinks by ``noise_decay`` per iteration; λ (``temperature``) is in cost units. The result is the
best plan evaluated: the final mean or the best sample seen (the warm start included), so a solve
never returns a plan worse than its warm start.

Two engines do the sampling and the update (``engine``):

- ``torch`` (the default): the update above, written here in torch: the mean itself evaluated as
  sample 0 of every iteration (K + 1 rows per row, one objective call), the noise (K, d), shared by
  all rows, from a :class:`torch.Generator` seeded with ``seed`` at every solve. No extra needed.
- ``pytorch_mppi`` (the ``mppi`` extra, ``pip install 'nnmpc[mppi]'``; without it this engine
  raises :class:`MissingExtraError`, and ``nnmpc-run`` exits 2 with the install line): the
  :class:`pytorch_mppi.MPPI_Batched` update of the PyPI package ``pytorch-mppi``, one environment per
  row, kept as the baseline that users of that package get. Its interface is per step (dynamics
  (N·K, n_x) → (N·K, n_x) and a running cost per step of the horizon), and this objective is a cost
  of the whole plan through a model with history (θ(k−1), u(k−1), the disturbance estimate) and
  moving obstacles, so the adaptor's "state" is the plan built so far: the dynamics writes u_t into
  it, the running cost is zero until the last step of N_C, where one objective call evaluates all
  R·K plans. The package draws its noise from the global RNG, (K, N_C, n) shared by all
  environments: it is drawn under :func:`torch.random.fork_rng` seeded with ``seed`` at every solve
  (the caller's RNG is left as it was). The warm start is evaluated first (the package does not
  evaluate its mean).

Why the update is written here: the package's weights carry the information-theoretic control cost
of Williams et al., exp(−(S_k + λ Σ_t U_tᵀ Σ⁻¹ ε_k,t) / λ) = exp(−S_k / λ) · exp(−Σ_t U_tᵀ Σ⁻¹ ε_k,t),
whose second factor does not depend on λ and, with U in volts and σ a fraction of u_max, dominates:
the mean is pulled toward zero input, an optimum of J plus a control cost this objective does not
have, and the package offers no switch for it (``u_scale`` cancels out of the term). On the S2
problems its mean stops improving after two iterations and its result is its best sample
(``benchmarks/solver.py --mppi``).

Either way a row's noise does not depend on the other rows, so a batched solve equals B single
solves (to the round-off of the batched products), and the closed loop draws the same noise
sequence at every sample (deterministic runs).

Why pgn is ahead on these problems (``benchmarks/solver.py``): Gauss–Newton reads the residuals'
Jacobian (exact first-order information and a curvature for every direction at once, one
evaluation of R·5 rows per iteration), where a sampling method learns the descent direction from
cost values alone: its work to a given accuracy grows with K·N_C·n and with the accuracy asked.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from nnmpc.errors import UserError
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import MPCProblem
from nnmpc.mpc.solvers.base import Optimum, Solver
from nnmpc.mpc.solvers.gauss_newton import select_evaluation

__all__ = ["ENGINES", "INSTALL_HINT", "MPPI", "MissingExtraError"]

INSTALL_HINT = "pip install 'nnmpc[mppi]' (or pip install 'pytorch-mppi>=0.9,<0.10')"
#: the sampling engines (module docstring)
ENGINES = ("torch", "pytorch_mppi")
#: the cost a non-finite sample is given (finite, so that the weights of a row stay defined)
_BAD_COST = 1e30


class MissingExtraError(UserError, ImportError):
    """``solver=mppi`` with ``engine=pytorch_mppi`` where the package is not installed."""


def import_pytorch_mppi() -> Any:
    """The ``pytorch_mppi`` module, or a :class:`MissingExtraError` with the install line."""
    try:
        import pytorch_mppi
    except ImportError as exc:
        raise MissingExtraError(f"solver=mppi (solver.engine=pytorch_mppi) needs the optional dependency "
                                f"pytorch-mppi: {INSTALL_HINT}; or solver.engine=torch") from exc
    return pytorch_mppi


class MPPI(Solver):
    """MPPI on the input box (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.base.Solver`'s; ``multi_start`` defaults to 1):
        samples: K perturbed plans per row and iteration (>= 1).
        iterations: MPPI updates per solve (>= 1).
        temperature: λ > 0, cost units.
        noise: σ > 0 of the perturbations, x = u / u_max units.
        noise_decay: factor in (0, 1] on σ after each iteration.
        engine: ``"torch"`` (written here) or ``"pytorch_mppi"`` (the package's update).

    Raises:
        ValueError: a bad option (naming its ``solver.`` key).
        MissingExtraError: ``engine="pytorch_mppi"`` without the package.
    """

    name = "mppi"
    inference_mode = True

    def __init__(self, objective: MPCObjective, u_max: float | torch.Tensor, multi_start: int = 1, seed: int = 0,
                 dtype: torch.dtype = torch.float64, samples: int = 32, iterations: int = 6,
                 temperature: float = 1e-2, noise: float = 0.2, noise_decay: float = 0.7,
                 engine: str = "torch"):
        super().__init__(objective, u_max, multi_start, seed, dtype)
        if isinstance(samples, bool) or int(samples) != samples or samples < 1:
            raise ValueError(f"solver.samples={samples!r} is invalid: allowed an integer >= 1")
        if isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
            raise ValueError(f"solver.iterations={iterations!r} is invalid: allowed an integer >= 1")
        if not (math.isfinite(temperature) and temperature > 0):
            raise ValueError(f"solver.temperature={temperature!r} is invalid: allowed a finite value > 0")
        if not (math.isfinite(noise) and noise > 0):
            raise ValueError(f"solver.noise={noise!r} is invalid: allowed a finite value > 0 (u / u_max units)")
        if not (math.isfinite(noise_decay) and 0 < noise_decay <= 1):
            raise ValueError(f"solver.noise_decay={noise_decay!r} is invalid: allowed (0, 1]")
        if engine not in ENGINES:
            raise ValueError(f"solver.engine={engine!r} is invalid: allowed one of {list(ENGINES)}")
        self.samples, self.iterations = int(samples), int(iterations)
        self.temperature, self.noise, self.noise_decay = float(temperature), float(noise), float(noise_decay)
        self.engine = engine
        self._mppi: Any = import_pytorch_mppi() if engine == "pytorch_mppi" else None

    # ------------------------------------------------------------------ evaluations
    def costs(self, problem: MPCProblem, x: torch.Tensor) -> torch.Tensor:
        """J (R,) at x (R, d) for ``problem`` (R rows), non-finite values as :data:`_BAD_COST`."""
        with torch.no_grad():
            f = self.objective(problem, self.to_plan(x)).total
        return torch.where(torch.isfinite(f), f, _BAD_COST)

    def optimize(self, problem: MPCProblem, z0: torch.Tensor, counter: list[int]) -> Optimum:
        """The engine's iterations, then the final mean and the best plan evaluated, both evaluated
        in one call of 2R rows; each row keeps the lower (the mean on a tie), with its evaluation.
        Every row counts as converged: MPPI runs a fixed number of iterations."""
        x0 = z0.clamp(-1.0, 1.0)
        r, d = x0.shape
        run = self._torch_engine if self._mppi is None else self._package_engine
        mean, best, _ = run(problem, x0, counter)
        pair = torch.stack([mean, best], 1).view(2 * r, d)  # row-major: row i's mean, then its best
        with torch.no_grad():
            ev = self.objective(problem.repeat_interleave(2), self.to_plan(pair))
        counter[0] += 1
        total = torch.where(torch.isfinite(ev.total), ev.total, math.inf).view(r, 2)
        pick = torch.arange(r, device=x0.device) * 2 + (total[:, 1] < total[:, 0]).long()
        iterations = torch.full((r,), self.iterations, dtype=torch.long, device=x0.device)
        return Optimum(pair[pick], ev.total[pick], iterations, torch.ones(r, dtype=torch.bool, device=x0.device),
                       select_evaluation(ev, pick))

    # ------------------------------------------------------------------ the engines
    def _torch_engine(self, problem: MPCProblem, x: torch.Tensor, counter: list[int]
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The update of the module docstring: K + 1 rows per row (the mean, then K samples) in one
        call per iteration. Returns the final mean (R, d), the best sample (R, d) and its J (R,)."""
        r, d = x.shape
        k = self.samples + 1
        gen = torch.Generator(device=x.device).manual_seed(self.seed)
        rows = problem.repeat_interleave(k)
        best, f_best = x, torch.full((r,), math.inf, dtype=x.dtype, device=x.device)
        sigma = self.noise
        for _ in range(self.iterations):
            eps = sigma * torch.randn(self.samples, d, generator=gen, dtype=x.dtype, device=x.device)
            eps = torch.cat([torch.zeros_like(eps[:1]), eps])  # sample 0: the mean itself
            cand = (x.unsqueeze(1) + eps).clamp(-1.0, 1.0)  # (R, K + 1, d)
            f = self.costs(rows, cand.view(r * k, d)).view(r, k)
            counter[0] += 1
            low, arg = f.min(-1)
            better = low < f_best
            best = torch.where(better[:, None], cand[torch.arange(r, device=x.device), arg], best)
            f_best = torch.where(better, low, f_best)
            w = torch.softmax(-(f - low.unsqueeze(-1)) / self.temperature, dim=-1)  # (R, K + 1)
            x = (w.unsqueeze(-1) * cand).sum(1)
            sigma *= self.noise_decay
        return x, best, f_best

    def _package_engine(self, problem: MPCProblem, x: torch.Tensor, counter: list[int]
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """pytorch_mppi's :class:`MPPI_Batched` (one environment per row) through the plan-as-state
        adaptor of the module docstring. Returns the final mean (R, d), the best plan evaluated
        (the warm start or a sample) (R, d) and its J (R,)."""
        assert self._mppi is not None
        r, d = x.shape
        n_c, n = self.objective.control_horizon, self.objective.n_joints
        k = self.samples
        device = x.device
        rows = problem.repeat_interleave(k)
        best, f_best = x, self.costs(problem, x)  # the warm start's cost
        counter[0] += 1
        seen: list[tuple[torch.Tensor, torch.Tensor]] = []

        def dynamics(state: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
            state = state.clone()
            state[:, t * n:(t + 1) * n] = u
            return state

        def running_cost(state: torch.Tensor, u: torch.Tensor, t: int) -> torch.Tensor:
            if t < n_c - 1:
                return torch.zeros(state.shape[0], dtype=state.dtype, device=device)
            plans = state / self.u_max.repeat(n_c)  # x units
            f = self.costs(rows, plans)
            counter[0] += 1
            seen.append((plans, f))
            return f

        u_max = self.u_max
        mean = self.to_plan(x)  # (R, N_C, n)
        sigma = self.noise
        devices = [device] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(self.seed)
            for _ in range(self.iterations):
                with torch.random.fork_rng(devices=devices):  # its initial U: drawn, then undone
                    ctrl = self._mppi.MPPI_Batched(
                        dynamics, running_cost, d, torch.diag((sigma * u_max) ** 2), num_envs=r, num_samples=k,
                        horizon=n_c, device=device, lambda_=self.temperature, u_min=-u_max, u_max=u_max,
                        step_dependent_dynamics=True)
                ctrl.U = mean.clone()
                ctrl.command(torch.zeros(r, d, dtype=x.dtype, device=device), shift_nominal_trajectory=False)
                mean = ctrl.U
                sigma *= self.noise_decay
        for plans, f in seen:
            f = f.view(r, k)
            low, arg = f.min(-1)
            better = low < f_best
            best = torch.where(better[:, None], plans.view(r, k, d)[torch.arange(r, device=device), arg], best)
            f_best = torch.where(better, low, f_best)
        return self.from_plan(mean), best, f_best
