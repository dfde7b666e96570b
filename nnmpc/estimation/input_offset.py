"""The input offset that makes a model reproduce a measured transition (offset-free MPC's
input-disturbance estimate, docs/model.md#disturbance).

Find the constant v (B, n), added to u(k) and u(k−1) as the model's rollout applies it, with
x̂(θ(k), θ(k−1), u(k) + v[, u(k−1) + v]) = x(θ(k+1)) for every joint, by Newton's method from a
start (default 0), each iterate clipped to ±bound. A load torque enters the motor equation
exactly as a voltage does (docs/model.md#eq-12), so v is the load seen through the model. The
model gives its output and the output's derivative in v
(:meth:`~nnmpc.predictors.base.OffsetModel.input_response`); the step depends on that
derivative's form:

- diagonal (B, n) (the paper's per-joint inputs: joint i's net sees only v_i): n scalar Newton
  steps; a joint whose output is flat in v (|∂x̂_i/∂v_i| ≤ 1e-9) keeps its iterate;
- a full Jacobian (B, n, n) that may be singular (every joint's input, ``all``, ``all+prev``: an
  input that no output sees): the damped least-squares step
  (JᵀJ + μ diag(JᵀJ) + δ I) Δv = Jᵀ r, μ = 1e-9, δ = 1e-14 max diag(JᵀJ), which is the
  minimum-norm step instead of a blow-up;
- a full Jacobian that is regular (the hybrid model: through the arm's dynamics): J Δv = r.

A non-finite step leaves the iterate; a non-finite result is 0. No gradient flows.

(Giving u(k−1) the previous sample's estimate instead, so that only u(k) carries the new one,
makes the recursion unstable with the packaged joint-MLP checkpoint: its estimates alternate in
sign and grow.)
"""

from __future__ import annotations

import math

import numpy as np
import torch

from nnmpc.predictors.base import InputResponse, OffsetModel

__all__ = ["newton_step", "solve_input_offset"]

#: μ and δ of the damped least-squares step
DAMPING, REGULARIZATION = 1e-9, 1e-14


def newton_step(response: InputResponse, residual: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The next iterate v + Δv (B, n) (unclipped) from the residual r = x − x̂(v) (B, n) and the
    model's ``response`` at v (see the module docstring for the three forms)."""
    jac = response.jacobian
    if jac.dim() == 2:
        ok = jac.abs() > 1e-9
        return torch.where(ok, v + residual / torch.where(ok, jac, torch.ones_like(jac)), v)
    if response.may_be_singular:
        eye = torch.eye(jac.shape[-1], dtype=v.dtype, device=v.device)
        jtj = jac.transpose(1, 2) @ jac
        diag = torch.diagonal(jtj, dim1=1, dim2=2)
        scale = diag.amax(-1, keepdim=True).clamp_min(1e-300)[..., None]
        lhs = jtj + DAMPING * torch.diag_embed(diag) + REGULARIZATION * scale * eye
        step = torch.linalg.solve(lhs, (jac.transpose(1, 2) @ residual.unsqueeze(-1)))[..., 0]
        return torch.where(torch.isfinite(step), v + step, v)
    # numpy's LAPACK solve, the float64 arithmetic this estimate has always had
    step_np = np.linalg.solve(jac.cpu().numpy(), residual.cpu().numpy()[..., None])[..., 0]
    step = torch.from_numpy(np.where(np.isfinite(step_np), step_np, 0.0)).to(v)
    return v + step


def solve_input_offset(model: OffsetModel, theta_next: torch.Tensor, theta: torch.Tensor,
                       theta_prev: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor | None = None,
                       start: torch.Tensor | None = None, bound: float | torch.Tensor = math.inf,
                       iterations: int | None = None) -> torch.Tensor:
    """The input offset v (B, n) with which ``model`` reproduces θ(k+1) = ``theta_next`` from
    θ(k), θ(k−1) (B, n) rad under u(k) (B, n) and, for prev-input models, u(k−1) (B, n), within
    ±``bound`` (one value or (n,)), by ``iterations`` Newton steps (default: the model's
    :attr:`~nnmpc.predictors.base.OffsetModel.newton_iterations`) from ``start`` (default 0)."""
    steps = int(model.newton_iterations if iterations is None else iterations)
    with torch.no_grad():
        target = model.target_of(theta_next, theta)
        v = torch.zeros_like(theta) if start is None else start.to(theta.dtype).clone()
        lim = torch.as_tensor(bound, dtype=theta.dtype, device=theta.device)
        for _ in range(steps):
            response = model.input_response(theta, theta_prev, u, u_prev, v)
            v = newton_step(response, target - response.value, v)
            v = torch.maximum(torch.minimum(v, lim), -lim)
        return torch.nan_to_num(v, nan=0.0)
