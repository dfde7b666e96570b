"""The paper's Lyapunov adaptation law for linear-in-the-weights output layers (docs/model.md#adaptation).

Eqs. [24], [25] with the η_i of [49]. For one output (joint i) with weights w_i(k−1) ∈ R^s in
force, features φ_i ∈ R^s of the inputs of sample k−1 (a 1 appended for the bias), the target
x_i(k) measured at sample k and the prediction x̂_i(k) made at sample k−1:

    Γ_i = x_i − w_i(k−1) φ_i                                 a-priori error
    e_i = x_i − x̂_i                                           identification error
    Ψ_i = φ_i / ‖φ_i‖² · (1 − λ_i |e_i| / (η_i + |Γ_i|))
    w_i(k) = w_i(k−1) + Ψ_i Γ_i

so that the a-posteriori error ε_i = x_i − w_i(k) φ_i = λ_i |e_i| Γ_i / (η_i + |Γ_i|), hence
|ε_i| < λ_i |e_i| for 0 < λ_i < 1, η_i > 0 (docs/model.md#theorem-1).

:func:`lyapunov_update` is the law as a pure function. :class:`LyapunovOptimizer` is the same law
as a ``torch.optim.Optimizer`` for the plain loop

    opt.zero_grad(); loss = 0.5 * ((x - (w * phi).sum(-1)) ** 2).sum(); loss.backward(); opt.step()

How the optimizer obtains φ and Γ (design). The gradient of ½Γ_i² with respect to w_i is
g_i = −Γ_i φ_i. The features end with the bias entry φ_i[s−1] = 1, so the gradient alone
determines both: Γ_i = −g_i[s−1] and φ_i = g_i / g_i[s−1] (for Γ_i ≠ 0; Γ_i = 0 means the law's
update Ψ_i Γ_i is zero anyway). No hook or side channel is needed, any loss that is a *sum* of
½Γ² terms over instances and joints works, and the rows of a parameter of any shape (..., s)
(e.g. (B, n, s): B instances × n joints) are updated independently. What the gradient cannot
carry is e_i when it differs from Γ_i: in the one-step loop the prediction x̂_i was made with
the weights in force and the same φ_i, so e_i = Γ_i, and that is the default. When they differ
(a prediction made by other weights, e.g. several updates per sample), pass
``set_context(e=...)`` (shape (...), one per row) before ``step()``. For a model whose features
carry no unit bias entry, pass ``set_context(phi=...)`` (shape (..., s)); Γ is then recovered as
−g·φ/‖φ‖². Context is consumed by the next ``step()``. The loss must be the plain sum of
½Γ² (no mean, no other factor), because the gradient's scale is read as Γ; ``grad_scale`` in
the param group divides it out otherwise (e.g. ``grad_scale=1/N`` for a mean over N rows).

Rows whose error is non-finite or larger than ``max_error`` (or whose φ is non-finite / zero)
are skipped: their weights are left unchanged, the skip is logged and counted
(``state[p]["skipped"]`` and :attr:`LyapunovOptimizer.last_info`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Sequence
from typing import Annotated, Any

import torch
from torch.optim import Optimizer

from nnmpc.params import gt, interval, one_of, per_joint, problems, raise_problems

log = logging.getLogger(__name__)

LAMBDA_DEFAULT = 0.9  # docs/model.md#gap-eta (the paper's "η_i = 0.01λ_i = 0.9" read as two constants)
ETA_DEFAULT = 0.01
MAX_ERROR_DEFAULT = 1.0e3
ERRORS = ("context", "own")

ScalarOrSeq = float | Sequence[float] | torch.Tensor


def _undecorated(method: Callable[..., Any]) -> Callable[..., Any]:
    """An ``Optimizer`` method without its ``torch._disable_dynamo`` guard (``__wrapped__``):
    the guard imports ``torch._dynamo`` at its first call, seconds of a run's start-up, and this
    law is never compiled."""
    return getattr(method, "__wrapped__", method)


#: λ_i's range (scalar or per joint): 0 < λ < 1
LAM = per_joint(interval(0, 1, "0 < lambda < 1"))
#: η_i's range: > 0 [49]
ETA = per_joint(gt(0))


def lyapunov_update(
    w: torch.Tensor,
    phi: torch.Tensor,
    target: torch.Tensor,
    prediction: torch.Tensor | None,
    lam: Annotated[ScalarOrSeq, LAM] = LAMBDA_DEFAULT,
    eta: Annotated[ScalarOrSeq, ETA] = ETA_DEFAULT,
    max_error: float = MAX_ERROR_DEFAULT,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """One step of the Lyapunov law, eqs. [24], [25], [49], batched over leading dims.

    Args:
        w: output weights w_i(k−1), shape (..., s).
        phi: features φ_i (with the bias 1 included), shape (..., s).
        target: x_i(k), shape (...).
        prediction: x̂_i(k), shape (...); ``None`` means x̂_i = w_i(k−1) φ_i (so e = Γ).
        lam: λ_i ∈ (0, 1), scalar or broadcastable to (...).
        eta: η_i > 0, scalar or broadcastable to (...).
        max_error: rows with |e| or |Γ| above this (or non-finite inputs) are not updated.

    Returns:
        ``(w_new, info)`` with w_new (..., s) and info tensors of shape (...): ``gamma`` (Γ),
        ``e``, ``eps`` (a-posteriori error x − w_new φ; 0 where skipped rows are not
        finite), ``valid`` (bool: row updated), and the scalars ``ete`` (Σ e² over valid rows,
        the paper's EᵀE of [26]) and ``n_skipped``.
    """
    raise_problems(problems(lyapunov_update, {"lam": lam, "eta": eta}))
    if w.shape != phi.shape:
        raise ValueError(f"w {tuple(w.shape)} and phi {tuple(phi.shape)} must have equal shapes")
    if target.shape != w.shape[:-1]:
        raise ValueError(f"target must have shape {tuple(w.shape[:-1])}, got {tuple(target.shape)}")
    lam_t = torch.as_tensor(lam, dtype=w.dtype, device=w.device)
    eta_t = torch.as_tensor(eta, dtype=w.dtype, device=w.device)
    wphi = (w * phi).sum(-1)
    gamma = target - wphi
    e = gamma if prediction is None else target - prediction
    phi2 = (phi * phi).sum(-1)
    valid = (
        torch.isfinite(gamma)
        & torch.isfinite(e)
        & torch.isfinite(phi2)
        & (phi2 > 0)
        & (gamma.abs() <= max_error)
        & (e.abs() <= max_error)
        & torch.isfinite(w).all(-1)
    )
    zero = torch.zeros((), dtype=w.dtype, device=w.device)
    gamma_s = torch.where(valid, gamma, zero)
    e_s = torch.where(valid, e, zero)
    phi2_s = torch.where(valid, phi2, torch.ones_like(phi2))
    phi_s = torch.where(valid.unsqueeze(-1), phi, zero)
    # Ψ Γ = φ/‖φ‖² · (1 − λ|e|/(η+|Γ|)) · Γ                                       [25], [49]
    gain = (1.0 - lam_t * e_s.abs() / (eta_t + gamma_s.abs())) * gamma_s / phi2_s
    w_new = w + phi_s * gain.unsqueeze(-1)  # [24]
    eps = torch.where(valid, target - (w_new * phi).sum(-1), zero)
    info = {
        "gamma": gamma,
        "e": e,
        "eps": eps,
        "valid": valid,
        "ete": (e_s * e_s).sum(),
        "n_skipped": (~valid).sum(),
    }
    return w_new, info


class LyapunovOptimizer(Optimizer):
    """The Lyapunov law [24], [25], [49] as an optimizer over linear output layers.

    Each parameter has shape (..., s): every row along the last dim is one output's weight
    vector w_i, whose features end with the bias entry 1 (as
    :meth:`nnmpc.predictors.joint_mlp.JointMLPPredictor.features` does). The loss must be
    ½ Σ Γ² summed over rows (see the module docstring for how φ and Γ are read from the
    gradient and how to pass e or φ explicitly).

    Args:
        params: parameters or param groups.
        lam: λ_i ∈ (0, 1), scalar or a sequence broadcastable to the row dims (e.g. n joints).
        eta: η_i > 0, same broadcasting.
        max_error: rows with |Γ| or |e| above this, or non-finite, are skipped and counted.
        grad_scale: the factor c in g = −c Γ φ (1 for a summed ½Γ² loss).
        error: which identification error e the law's gain [49] and bound use. ``"context"``: the
            e given by :meth:`set_context` (the prediction error of the model as the controller
            ran it, offsets included), else Γ. ``"own"``: always Γ, the error of the adapted
            layer's own prediction, as in the paper (where no offset exists the two agree). With
            a disturbance estimate, ``"own"`` keeps the law a slow learner of the model's error
            while the estimate follows what is left (docs/model.md#adaptation).

    State per parameter: ``step`` (updates done), ``skipped`` (rows skipped, total),
    ``last_e``, ``last_eps`` (rows' identification and a-posteriori errors at the last step),
    ``last_skipped`` (rows the last step skipped).
    :attr:`last_info` holds, for the last step, ``ete`` (Σ e², the paper's EᵀE), ``eps_max``,
    ``n_updated``, ``n_skipped`` as Python numbers.
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        lam: Annotated[ScalarOrSeq, LAM] = LAMBDA_DEFAULT,
        eta: Annotated[ScalarOrSeq, ETA] = ETA_DEFAULT,
        max_error: Annotated[float, gt(0)] = MAX_ERROR_DEFAULT,
        grad_scale: Annotated[float, gt(0)] = 1.0,
        error: Annotated[str, one_of(*ERRORS)] = "context",
    ) -> None:
        raise_problems(problems(LyapunovOptimizer, {"error": error}, "adaptation."))
        self.error = error
        defaults = {"lam": lam, "eta": eta, "max_error": max_error, "grad_scale": grad_scale}
        self._validate_group(defaults)
        super().__init__(params, defaults)
        for group in self.param_groups:
            self._validate_group(group)
        self._context: dict[int, dict[str, torch.Tensor]] = {}
        self.last_info: dict[str, float] = {}

    @staticmethod
    def _validate_group(group: dict[str, Any]) -> None:
        """A param group's lam, eta, max_error and grad_scale against the constructor's rules."""
        values = {k: group[k] for k in ("lam", "eta", "max_error", "grad_scale")}
        raise_problems(problems(LyapunovOptimizer, values, "adaptation."))

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        _undecorated(Optimizer.add_param_group)(self, param_group)
        self._validate_group(self.param_groups[-1])

    def zero_grad(self, set_to_none: bool = True) -> None:
        _undecorated(Optimizer.zero_grad)(self, set_to_none)

    def set_context(
        self,
        param: torch.Tensor | None = None,
        *,
        e: torch.Tensor | None = None,
        phi: torch.Tensor | None = None,
    ) -> None:
        """Give the next ``step()`` the identification error e (...) and/or features φ (..., s).

        ``param`` names the parameter they belong to; it may be omitted when the optimizer holds
        a single parameter. Both are optional: by default e = Γ and φ is read from the gradient.
        """
        params = [p for g in self.param_groups for p in g["params"]]
        if param is None:
            if len(params) != 1:
                raise ValueError("set_context: name the parameter (the optimizer holds several)")
            param = params[0]
        if not any(p is param for p in params):
            raise ValueError("set_context: parameter is not managed by this optimizer")
        ctx = self._context.setdefault(id(param), {})
        if e is not None:
            if e.shape != param.shape[:-1]:
                raise ValueError(
                    f"e must have shape {tuple(param.shape[:-1])}, got {tuple(e.shape)}"
                )
            ctx["e"] = e.detach()
        if phi is not None:
            if phi.shape != param.shape:
                raise ValueError(
                    f"phi must have shape {tuple(param.shape)}, got {tuple(phi.shape)}"
                )
            ctx["phi"] = phi.detach()

    def skipped(self, param: torch.Tensor) -> torch.Tensor | None:
        """(...) bool: ``param``'s rows the last step skipped (non-finite or |error| above
        ``max_error``); None before the first step."""
        state = self.state.get(param)
        return state.get("last_skipped") if state else None

    def a_posteriori(self, param: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(|ε|, λ|e|) (...) of ``param``'s rows at the last step: the a-posteriori error and its
        bound from Theorem 1, |ε_i| < λ_i |e_i| (docs/model.md#theorem-1); None before the first step."""
        state = self.state.get(param)
        if not state or "last_eps" not in state:
            return None
        group = next(g for g in self.param_groups if any(p is param for p in g["params"]))
        lam = torch.as_tensor(group["lam"], dtype=param.dtype, device=param.device)
        return state["last_eps"].abs(), lam * state["last_e"].abs()

    @torch.no_grad()
    def step(self, closure: Callable[[], torch.Tensor] | None = None) -> torch.Tensor | None:  # type: ignore[override]
        """Apply the law to every parameter with a gradient; returns the closure's loss."""
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        ete = 0.0
        eps_max = 0.0
        n_updated = 0
        n_skipped = 0
        for group in self.param_groups:
            for p in group["params"]:
                ctx = self._context.pop(id(p), {})
                if p.grad is None:
                    continue
                g = p.grad / group["grad_scale"]
                phi = ctx.get("phi")
                if phi is None:
                    # g = −Γ φ with φ[..., −1] = 1: Γ = −g[..., −1], φ = g / g[..., −1]. A row
                    # with Γ = 0 gets φ = (0, …, 0, 1); its update Ψ Γ is 0 whatever φ is.
                    gamma = -g[..., -1]
                    den = torch.where(gamma != 0, -gamma, torch.ones_like(gamma))
                    phi = g / den.unsqueeze(-1)
                    phi[..., -1] = 1.0
                else:
                    phi2 = (phi * phi).sum(-1)
                    gamma = -(g * phi).sum(-1) / torch.where(phi2 > 0, phi2, torch.ones_like(phi2))
                # Γ = x − wφ, so x = Γ + wφ (the law only needs x through Γ).
                target = gamma + (p * phi).sum(-1)
                e = ctx.get("e") if self.error == "context" else None
                prediction = None if e is None else target - e
                w_new, info = lyapunov_update(
                    p, phi, target, prediction, group["lam"], group["eta"], group["max_error"]
                )
                valid = info["valid"]
                p.copy_(w_new)  # w_new == p on skipped rows
                skipped = ~valid
                n_skip = int(skipped.sum())
                state = self.state[p]
                # Python ints: Optimizer.load_state_dict would cast tensors to the param dtype.
                state["step"] = int(state.get("step", 0)) + 1
                state["skipped"] = int(state.get("skipped", 0)) + n_skip
                state["last_e"] = info["e"].clone()
                state["last_eps"] = info["eps"].clone()
                state["last_skipped"] = skipped.clone()
                if n_skip:
                    log.warning(
                        "LyapunovOptimizer: skipped %d of %d rows (non-finite or |error| > %g)",
                        n_skip,
                        skipped.numel(),
                        group["max_error"],
                    )
                ete += float(info["ete"])
                if bool(info["valid"].any()):
                    eps_max = max(eps_max, float(info["eps"].abs().max()))
                n_updated += int(valid.sum())
                n_skipped += n_skip
        self._context.clear()
        self.last_info = {
            "ete": ete,
            "eps_max": eps_max,
            "n_updated": n_updated,
            "n_skipped": n_skipped,
        }
        return loss
