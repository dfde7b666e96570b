"""Learned joint-space prediction model: one small MLP per joint (docs/model.md#joint-predictors, paper eqs. [13]–[15]).

Joint ``i``'s net maps z_i(k) = (θ(k), Δθ(k), u_i(k)) ∈ R^{2n+1} (9 inputs for n = 4, the paper's
``inputs="paper"``, where u is the motor voltage V), with Δθ(k) = θ(k) − θ(k−1), or, with
``inputs="paper+prev_voltage"``, z_i(k) = (θ(k), Δθ(k), u_i(k), u_i(k−1)) ∈ R^{2n+2} (10 inputs),
or with every joint's input (``inputs="all"``: z_i(k) = (θ(k), Δθ(k), u(k)) ∈ R^{3n};
``inputs="all+prev"``: z_i(k) = (θ(k), Δθ(k), u(k), u(k−1)) ∈ R^{4n}), through ``hidden`` tanh
units to one linear output

    x̂_i(k+1) = w_i φ_i(k),     φ_i(k) = [tanh(W1_i s_i(z_i(k)) + b1_i), 1] ∈ R^{hidden+1}

where s_i is the fixed input scaling z ↦ (z − offset_i) / scale_i (buffers). The output target
x_i is either the next angle θ_i(k+1) (``target="angle"``, the paper's eq. [15]) or the
increment θ_i(k+1) − θ_i(k) (``target="increment"``, allowed by docs/model.md#joint-predictors); the Lyapunov law of
docs/model.md#adaptation applies to w_i unchanged in both cases because the output is linear in w_i.

Why u_i(k−1): the paper's motors have a mechanical time constant (≈ 3.3 s) long against
T = 0.5 s, so the joint velocity at sample k is not determined by (θ(k), Δθ(k)) alone: Δθ(k) is
the mean speed over [k−1, k] under V(k−1), and the speed at k depends on that voltage too. The
paper's inputs leave an error at every voltage switch that no fit removes; the previous input
removes most of it. Every method takes an optional ``u_prev`` = u(k−1) (B, n): a "paper" model
ignores it, a "paper+prev_voltage" model raises ``ValueError`` without it
(:attr:`JointMLPPredictor.uses_previous_input`).

All n joints are evaluated in one batched call. The hidden layer (W1 (n, h, n_in), b1 (n, h))
is shared by every instance: it is pretrained offline and frozen online. The output layer is
one row per joint *per instance*: ``w_out`` has shape (n_instances, n, h+1) with the bias last,
so B robots can adapt their models independently (the shape a ``LyapunovOptimizer`` expects).
An ``n_instances == 1`` model broadcasts over any batch size; a batch of r·n_instances rows is
read problem-major (rows b·r … b·r + r − 1 use instance b), as multi-start solvers repeat them.

Offsets (offset-free MPC, :class:`~nnmpc.predictors.base.OffsetModel`): :meth:`step` and
:meth:`rollout` add an optional per-row output offset d (B, n), in target units, to every
one-step output, x̂_i(k+1) = w_i φ_i(k) + d_i, and an input offset (B, n) to u(k) and u(k−1),
inside the fed-back loop (so each corrected prediction is the next step's input). They are given
per call (``offset=``, ``input_offset=``; the NMPC problem carries the disturbance estimate's,
:class:`~nnmpc.mpc.rollout.MPCProblem`), one row per batch row (or 1, or rows dividing the batch,
problem-major); None means no offset and the exact previous arithmetic. The raw output
:meth:`output` and :meth:`one_step_loss` (what the adaptation law sees) never include them.

Why every joint's input (``all``, ``all+prev``): a torque-driven arm's joints are coupled through
M(θ)⁻¹ (joint i accelerates under every joint's torque), which the paper's per-joint inputs cannot
express; behind the paper's gears (R = 1/100, 1/10) the motor inertia J_m/R² dominates M and the
joints are nearly decoupled. The input part of every net's pre-activation is then a dense
(n, n·h) map of u instead of a block-diagonal one; everything else is the same.

Units: θ rad, Δθ rad per sample, u in the actuator's unit (V for the paper's motors, N m for
torque-driven arms).
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Literal

import torch
from torch import nn

from nnmpc.linalg import batched_matmul, rowwise_matmul
from nnmpc.predictors.base import InputResponse, OffsetModel

Target = Literal["angle", "increment"]
_TARGETS = ("angle", "increment")
Inputs = Literal["paper", "paper+prev_voltage", "all", "all+prev"]
INPUTS = ("paper", "paper+prev_voltage", "all", "all+prev")
#: the options whose nets take u(k−1) too
PREV_INPUTS = ("paper+prev_voltage", "all+prev")
#: the options whose nets see every joint's input
ALL_INPUTS = ("all", "all+prev")
# (A, Wv, Wp, b) of JointMLPPredictor._effective_hidden; Wp is None without the previous input.
# Wv, Wp: (n, h) per-joint gains ("paper" inputs) or dense (n, n·h) maps of u ("all" inputs).
_Hidden = tuple[torch.Tensor, torch.Tensor, "torch.Tensor | None", torch.Tensor]


class JointMLPPredictor(OffsetModel):
    """n per-joint MLPs (n_in → hidden tanh → 1) with per-instance output layers.

    Args:
        n_joints: number of joints n (4 for the paper arm).
        hidden: hidden units per joint net (10 in the paper).
        target: ``"angle"`` (predict θ_i(k+1)) or ``"increment"`` (predict θ_i(k+1) − θ_i(k)).
        n_instances: number of independent output layers (B robots); 1 broadcasts.
        in_offset, in_scale: input scaling, shape (n, n_in) or (n_in,) (broadcast to every
            joint); inputs enter the nets as (z − in_offset) / in_scale. Default 0 and 1.
        generator: RNG for the initial weights (PyTorch ``nn.Linear`` style uniform init).
        dtype: parameter dtype.
        inputs: ``"paper"`` (z_i = (θ, Δθ, u_i(k)), n_in = 2n+1), ``"paper+prev_voltage"``
            (z_i = (θ, Δθ, u_i(k), u_i(k−1)), n_in = 2n+2), ``"all"`` (z_i = (θ, Δθ, u(k)),
            n_in = 3n) or ``"all+prev"`` (z_i = (θ, Δθ, u(k), u(k−1)), n_in = 4n).

    Parameters: ``W1`` (n, h, n_in), ``b1`` (n, h), ``w_out`` (n_instances, n, h+1).
    Buffers: ``in_offset``, ``in_scale`` (n, n_in).

    Change weights through the parameters (``with torch.no_grad(): m.W1.copy_(...)``,
    ``load_state_dict``, an optimizer), not through ``.data``: the frozen hidden layer's scaled
    copy used by :meth:`rollout` is cached on the tensors' version counters.
    """

    in_offset: torch.Tensor
    in_scale: torch.Tensor

    def __init__(
        self,
        n_joints: int = 4,
        hidden: int = 10,
        target: Target = "increment",
        n_instances: int = 1,
        in_offset: torch.Tensor | None = None,
        in_scale: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        dtype: torch.dtype = torch.float32,
        inputs: Inputs = "paper",
    ) -> None:
        super().__init__()
        if target not in _TARGETS:
            raise ValueError(f"target must be one of {_TARGETS}, got {target!r}")
        if inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
        if n_joints < 1 or hidden < 1 or n_instances < 1:
            raise ValueError(
                f"n_joints, hidden and n_instances must be >= 1, got {n_joints}, {hidden}, "
                f"{n_instances}"
            )
        self.n_joints = n_joints
        self.hidden = hidden
        self.target = target
        self.inputs = inputs
        n_u = n_joints if inputs in ALL_INPUTS else 1  # input entries per u(k) in each net
        n_in = 2 * n_joints + n_u * (2 if inputs in PREV_INPUTS else 1)
        self.n_inputs = n_in
        bound1 = 1.0 / n_in**0.5
        bound2 = 1.0 / hidden**0.5
        w1 = torch.rand(n_joints, hidden, n_in, generator=generator, dtype=torch.float64) * 2 - 1
        b1 = torch.rand(n_joints, hidden, generator=generator, dtype=torch.float64) * 2 - 1
        wo = torch.rand(1, n_joints, hidden + 1, generator=generator, dtype=torch.float64) * 2 - 1
        self.W1 = nn.Parameter((w1 * bound1).to(dtype))
        self.b1 = nn.Parameter((b1 * bound1).to(dtype))
        self.w_out = nn.Parameter((wo * bound2).to(dtype).repeat(n_instances, 1, 1))
        self._rows: torch.Tensor | None = None  # see instance_rows
        self._cache: tuple | None = None
        self.register_buffer("in_offset", self._scaling(in_offset, 0.0, dtype))
        self.register_buffer("in_scale", self._scaling(in_scale, 1.0, dtype))
        if not bool((self.in_scale > 0).all()):
            raise ValueError("in_scale must be > 0 everywhere")

    # ------------------------------------------------------------------ construction helpers
    def _scaling(self, value: torch.Tensor | None, fill: float, dtype: torch.dtype) -> torch.Tensor:
        shape = (self.n_joints, self.n_inputs)
        if value is None:
            return torch.full(shape, fill, dtype=dtype)
        value = torch.as_tensor(value, dtype=dtype)
        try:
            return value.expand(shape).clone()
        except RuntimeError as exc:
            raise ValueError(
                f"input scaling must broadcast to {shape}, got {tuple(value.shape)}"
            ) from exc

    @property
    def uses_previous_input(self) -> bool:
        """Whether the nets take u(k−1) (``inputs="paper+prev_voltage"`` or ``"all+prev"``)."""
        return self.inputs in PREV_INPUTS

    @property
    def couples_inputs(self) -> bool:
        """Whether every joint's net sees every joint's input (``inputs="all"``, ``"all+prev"``)."""
        return self.inputs in ALL_INPUTS

    @property
    def n_instances(self) -> int:
        """Number of independent output layers (first dim of ``w_out``)."""
        return self.w_out.shape[0]

    def expand(self, n_instances: int, freeze_hidden: bool = True) -> JointMLPPredictor:
        """A copy with ``n_instances`` output layers, each a copy of this model's.

        This model must have 1 instance (replicated) or already ``n_instances`` (copied).
        The hidden layer is copied; with ``freeze_hidden`` it gets ``requires_grad=False``
        (the online setting: only output layers adapt).
        """
        if self.n_instances not in (1, n_instances):
            raise ValueError(
                f"cannot expand a model with {self.n_instances} instances to {n_instances}"
            )
        new = copy.deepcopy(self)
        with torch.no_grad():
            new.w_out = nn.Parameter(self.w_out.detach().expand(n_instances, -1, -1).clone())
        if freeze_hidden:
            new.freeze_hidden()
        return new

    def freeze_hidden(self) -> JointMLPPredictor:
        """Stop gradients into the shared hidden layer (W1, b1); returns self."""
        self.W1.requires_grad_(False)
        self.b1.requires_grad_(False)
        return self

    def adaptable_parameters(self) -> list[nn.Parameter]:
        """The adaptable output layers, ``[w_out]`` of shape (n_instances, n, h+1)."""
        return [self.w_out]

    def hidden_parameters(self) -> list[nn.Parameter]:
        """The shared hidden layer, ``[W1, b1]``."""
        return [self.W1, self.b1]

    # ------------------------------------------------------------------ core maths
    def _effective_hidden(self) -> _Hidden:
        """Input scaling folded into the hidden layer.

        Returns A (2n, n·h) acting on the state (θ, Δθ) shared by every joint, Wv acting on the
        input u(k), Wp on the previous input u(k−1) (None without it) and b (n, h), so that the
        hidden pre-activation of joint i is (θ, Δθ) A[:, i] + u_i(k) Wv_i [+ u_i(k−1) Wp_i] + b_i
        with per-joint Wv, Wp (n, h) for "paper" inputs, and (θ, Δθ) A + u(k) Wv [+ u(k−1) Wp] + b
        with dense Wv, Wp (n, n·h) for "all" inputs (column i·h + k: joint i's unit k).
        """
        n, h = self.n_joints, self.hidden
        w_eff = self.W1 / self.in_scale.unsqueeze(1)  # (n, h, n_in)
        b_eff = self.b1 - (w_eff * self.in_offset.unsqueeze(1)).sum(-1)  # (n, h)
        a = w_eff[..., : 2 * n].reshape(n * h, 2 * n).t()  # (2n, n*h)
        if self.couples_inputs:
            wv = w_eff[..., 2 * n : 3 * n].reshape(n * h, n).t()  # (n, n*h)
            wp = w_eff[..., 3 * n : 4 * n].reshape(n * h, n).t() if self.uses_previous_input else None
            return a, wv, wp, b_eff
        wp = w_eff[..., 2 * n + 1] if self.uses_previous_input else None
        return a, w_eff[..., 2 * n], wp, b_eff

    def _rollout_weights(self) -> tuple[torch.Tensor | None, ...]:
        """(M, Wv, Wp, b): hidden pre-activation [θ(k), θ(k−1)] M + u_i(k) Wv_i
        [+ u_i(k−1) Wp_i] + b_i.

        From pre_i = θ(k) A_θ + (θ(k) − θ(k−1)) A_Δ + …: M = [A_θ + A_Δ; −A_Δ] (2n, n·h).
        Cached while the hidden layer is frozen (no grad) and unchanged (tensor version
        counters), since the NMPC calls ``rollout`` many times per sample.
        """
        return self._cached()[1]

    def _cached(self) -> tuple[tuple | None, tuple, dict[int, tuple[torch.Tensor, torch.Tensor]]]:
        """(key, rollout weights, u maps by horizon); key None: not cached (trainable)."""
        frozen = not (self.W1.requires_grad or self.b1.requires_grad)
        if torch.compiler.is_compiling():  # traced once into the graph: no cache
            n = self.n_joints
            a, wv, wp, b = self._effective_hidden()
            return None, (torch.cat([a[:n] + a[n:], -a[n:]]), wv, wp, b), {}
        tensors = (self.W1, self.b1, self.in_scale, self.in_offset)
        # tensors made under inference_mode cannot be saved for backward: not shared across modes
        key = (*((t._version, t.data_ptr(), t.dtype, t.device) for t in tensors), torch.is_inference_mode_enabled())
        if frozen and self._cache is not None and self._cache[0] == key:
            return self._cache
        n = self.n_joints
        a, wv, wp, b = self._effective_hidden()
        maps: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        entry = (key if frozen else None, (torch.cat([a[:n] + a[n:], -a[n:]]), wv, wp, b), maps)
        self._cache = entry if frozen else None
        return entry

    def _input_map(self, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """G ((H+1)·n, H·n·h) and c ((H·n·h,)): the u and bias part of all H steps'
        pre-activations is [u(k−1), u(k), …, u(k+H−1)] (B, (H+1)·n) @ G + c (row by row).

        Step j's block of G takes u(k+j) through Wv and u(k+j−1) through Wp (zero rows without
        previous inputs), block-diagonal in the joints for "paper" inputs (joint i's units see u_i
        only), dense for "all" inputs. One product for the whole horizon is the fastest form at
        NMPC sizes; G is cached per horizon with the hidden weights.
        """
        _, weights, maps = self._cached()
        if horizon in maps:
            return maps[horizon]
        _, wv, wp, b = weights
        assert wv is not None and b is not None
        n, h = self.n_joints, self.hidden
        eye = torch.eye(n, dtype=wv.dtype, device=wv.device)

        def spread(w: torch.Tensor) -> torch.Tensor:  # (n, n·h): dense as given, or block-diagonal
            return w if self.couples_inputs else (eye.unsqueeze(-1) * w).reshape(n, n * h)

        # row t of the sequence is u(k+t−1): step j's own u is row j+1, its previous row j
        shift = torch.eye(horizon + 1, dtype=wv.dtype, device=wv.device)
        s_own, s_prev = shift[:, 1:], shift[:, :-1]  # (H+1, H)
        g = torch.einsum("tj,ik->tijk", s_own, spread(wv))
        if wp is not None:
            g = g + torch.einsum("tj,ik->tijk", s_prev, spread(wp))
        out = (g.reshape((horizon + 1) * n, horizon * n * h), b.reshape(-1).repeat(horizon))
        if not torch.compiler.is_compiling() and self._cache is not None:
            maps[horizon] = out
        return out

    @contextlib.contextmanager
    def instance_rows(self, index: torch.Tensor) -> Iterator[None]:
        """Within the block, a batch of R rows takes instance ``index[r]`` (R,) long for row r:
        its output layer (offsets are given per row). Lets a solver evaluate any subset or block
        of a campaign's rows (each robot's rows keep their robot's weights), instead of batches
        of r·n_instances problem-major rows only."""
        before = self._rows
        self._rows = index
        try:
            yield
        finally:
            self._rows = before

    def _check_instances(self, batch: int) -> None:
        if self._rows is not None:
            if self._rows.shape[0] != batch:
                raise ValueError(f"batch size {batch} does not match the {self._rows.shape[0]} instance rows")
            return
        inst = self.n_instances
        if inst != 1 and batch % inst != 0:
            raise ValueError(
                f"batch size {batch} is not a multiple of n_instances={inst} "
                "(use expand(B) or a single-instance model)"
            )

    def _instance_weights(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Output weights (I', n, h) and biases (I', n) for a batch, I' ∈ {1, batch}.

        A batch of r·I rows (I = n_instances) is problem-major: rows b·r … b·r + r − 1 use
        instance b (``repeat_interleave``, as the shooting solver's multi-start builds it).
        """
        w: torch.Tensor = self.w_out
        inst = self.n_instances
        if self._rows is not None and inst != 1:
            w = w[self._rows]
        elif inst not in (1, batch):
            w = w.repeat_interleave(batch // inst, 0)
        return w[..., : self.hidden], w[..., self.hidden]

    def _offset_rows(self, offset: torch.Tensor | None, batch: int) -> torch.Tensor | None:
        """An offset (R, n) for a batch: rows R ∈ {1, batch}, or R dividing batch (problem-major,
        like the output layers: rows b·r … b·r + r − 1 take row b); within :meth:`instance_rows`
        it is one row per batch row, as the problem's rows are selected. None: no offset."""
        if offset is None:
            return None
        if offset.dim() != 2 or offset.shape[-1] != self.n_joints:
            raise ValueError(f"offset must be (B, {self.n_joints}), got {tuple(offset.shape)}")
        rows = offset.shape[0]
        if rows in (1, batch):
            return offset
        if batch % rows != 0:
            raise ValueError(f"offset has {rows} rows; batch size {batch} is not a multiple of it")
        return offset.repeat_interleave(batch // rows, 0)

    def _hidden(
        self,
        state: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None,
        eff: _Hidden,
    ) -> torch.Tensor:
        """tanh activations (B, n, h) from state (B, 2n) = (θ, Δθ), u(k) (B, n) and, for
        prev-input inputs, u(k−1) (B, n)."""
        a, wv, wp, b = eff
        if self.couples_inputs:
            pre_flat = rowwise_matmul(state, a) + rowwise_matmul(u, wv)
            if wp is not None:
                assert u_prev is not None  # _check enforces it
                pre_flat = pre_flat + rowwise_matmul(u_prev, wp)
            return torch.tanh(pre_flat.view(state.shape[0], self.n_joints, self.hidden) + b)
        pre = rowwise_matmul(state, a).view(state.shape[0], self.n_joints, self.hidden)
        pre = pre + u.unsqueeze(-1) * wv + b
        if wp is not None:
            assert u_prev is not None  # _check enforces it
            pre = pre + u_prev.unsqueeze(-1) * wp
        return torch.tanh(pre)

    def _out(self, act: torch.Tensor) -> torch.Tensor:
        """Linear output x̂ (B, n) = w φ from tanh activations (B, n, h)."""
        w_h, bias = self._instance_weights(act.shape[0])
        return torch.linalg.vecdot(act, w_h) + bias

    def _check(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None,
        instances: bool = True,
    ) -> None:
        n = self.n_joints
        if theta.dim() != 2 or theta.shape[-1] != n:
            raise ValueError(f"theta must be (B, {n}), got {tuple(theta.shape)}")
        if theta_prev.shape != theta.shape:
            raise ValueError(
                f"theta_prev must match theta {tuple(theta.shape)}, got {tuple(theta_prev.shape)}"
            )
        if u.shape[0] != theta.shape[0] or u.shape[-1] != n:
            raise ValueError(f"u batch/joints must match theta, got {tuple(u.shape)}")
        if self.uses_previous_input:
            if u_prev is None:
                raise ValueError(
                    f"this model has inputs={self.inputs!r}: pass u_prev=u(k−1), "
                    f"the u applied over the previous sample, shape (B, {n})"
                )
            if u_prev.shape != theta.shape:
                raise ValueError(
                    f"u_prev must be (B, n) = {tuple(theta.shape)}, "
                    f"got {tuple(u_prev.shape)}"
                )
        if instances:
            self._check_instances(theta.shape[0])

    # ------------------------------------------------------------------ public API
    def features(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """φ (B, n, h+1): hidden activations of every joint net with a 1 appended (bias).

        theta, theta_prev: θ(k), θ(k−1) (B, n) rad; u: u(k) (B, n) ; u_prev:
        u(k−1) (B, n)  (required by prev-input models, ignored by "paper" ones).
        Independent of the output layers, so B need not match ``n_instances``.
        """
        self._check(theta, theta_prev, u, u_prev, instances=False)
        state = torch.cat([theta, theta - theta_prev], dim=-1)
        act = self._hidden(state, u, u_prev, self._effective_hidden())
        return torch.cat([act, torch.ones_like(act[..., :1])], dim=-1)

    def output(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Raw net output x̂ (B, n) = w φ, in target units (rad: angle or increment), eq. [15]."""
        self._check(theta, theta_prev, u, u_prev)
        state = torch.cat([theta, theta - theta_prev], dim=-1)
        return self._out(self._hidden(state, u, u_prev, self._effective_hidden()))

    def input_response(self, theta: torch.Tensor, theta_prev: torch.Tensor, u: torch.Tensor,
                       u_prev: torch.Tensor | None, v: torch.Tensor) -> InputResponse:
        """x̂(v) = w φ(θ, Δθ, u + v[, u(k−1) + v]) (B, n) in target units (v enters both inputs,
        as :meth:`rollout` applies it) and ∂x̂/∂v: with the paper's per-joint inputs the diagonal
        (B, n) (joint i's net sees only v_i), with every joint's input (``all``, ``all+prev``)
        the Jacobian (B, n, n), J_ij = Σ_k w_ik (1 − tanh²) ∂pre_ik/∂v_j, which may be singular.
        No gradient flows."""
        self._check(theta, theta_prev, u, u_prev)
        with torch.no_grad():
            a, wv, wp, b = self._effective_hidden()
            state = torch.cat([theta, theta - theta_prev], dim=-1)
            w_h, bias = self._instance_weights(theta.shape[0])
            if self.couples_inputs:
                return self._coupled_response(state, u, u_prev, (a, wv, wp, b), w_h, bias, v)
            pre0 = rowwise_matmul(state, a).view(theta.shape[0], self.n_joints, self.hidden) + u.unsqueeze(-1) * wv + b
            gain = wv
            if wp is not None:
                assert u_prev is not None  # _check enforces it
                pre0 = pre0 + u_prev.unsqueeze(-1) * wp
                gain = wv + wp
            act = torch.tanh(pre0 + v.unsqueeze(-1) * gain)
            value = torch.linalg.vecdot(act, w_h) + bias
            return InputResponse(value, torch.linalg.vecdot((1 - act * act) * gain, w_h))  # ∂x_i/∂v_i (B, n)

    def _coupled_response(self, state: torch.Tensor, u: torch.Tensor, u_prev: torch.Tensor | None, eff: _Hidden,
                          w_h: torch.Tensor, bias: torch.Tensor, v: torch.Tensor) -> InputResponse:
        """:meth:`input_response` for "all" inputs: the n × n Jacobian, batched."""
        a, wv, wp, b = eff
        batch, n, h = state.shape[0], self.n_joints, self.hidden
        pre0 = rowwise_matmul(state, a) + rowwise_matmul(u, wv) + b.reshape(-1)  # (B, n·h)
        gain = wv if wp is None else wv + wp  # (n, n·h): v enters u(k) and u(k−1)
        if wp is not None:
            assert u_prev is not None  # _check enforces it
            pre0 = pre0 + rowwise_matmul(u_prev, wp)
        act = torch.tanh(pre0 + rowwise_matmul(v, gain)).view(batch, n, h)
        value = torch.linalg.vecdot(act, w_h) + bias  # (B, n)
        # J[b, i, j] = Σ_k w_ik (1 − act_ik²) gain[j, i, k]
        jac = torch.einsum("bik,jik->bij", (1 - act * act) * w_h, gain.view(n, n, h))
        return InputResponse(value, jac, may_be_singular=True)

    def target_of(self, theta_next: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """The output layer's target x (B, n): θ(k+1) (angle) or θ(k+1) − θ(k) (increment)."""
        return theta_next if self.target == "angle" else theta_next - theta

    def one_step_loss(
        self,
        theta_next: torch.Tensor,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """½ Σ_{b,i} (x_{b,i} − w_{b,i} φ_{b,i})², summed over instances and joints (scalar).

        Its gradient w.r.t. w_out[b, i] is −Γ_{b,i} φ_{b,i}, which is what
        :class:`nnmpc.adaptation.lyapunov.LyapunovOptimizer` reads (docs/model.md#adaptation).
        theta_next = θ(k+1) measured, theta = θ(k), theta_prev = θ(k−1), u = u(k),
        u_prev = u(k−1) (prev-input models only).
        """
        x_hat = self.output(theta, theta_prev, u, u_prev)
        gamma = self.target_of(theta_next, theta) - x_hat
        return 0.5 * (gamma**2).sum()

    def step(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        u: torch.Tensor,
        u_prev: torch.Tensor | None = None,
        offset: torch.Tensor | None = None,
        input_offset: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1) (B, n) rad from θ(k), θ(k−1) (B, n) rad, u(k) (B, n) and, for
        prev-input models, u(k−1) (B, n); ``offset`` (B, n) in target units is added to the
        output, ``input_offset`` (B, n) to u(k) and u(k−1) (None: none)."""
        v = self._offset_rows(input_offset, theta.shape[0])
        if v is not None:
            u = u + v
            u_prev = None if u_prev is None else u_prev + v
        x = self.output(theta, theta_prev, u, u_prev)
        d = self._offset_rows(offset, theta.shape[0])
        if d is not None:
            x = x + d
        return x if self.target == "angle" else theta + x

    def rollout(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        inputs: torch.Tensor,
        u_prev: torch.Tensor | None = None,
        offset: torch.Tensor | None = None,
        input_offset: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """θ̂(k+1..k+H) (B, H, n) rad, feeding predictions back; inputs u(k..k+H−1) (B, H, n)
        ; u_prev u(k−1) (B, n)  (prev-input models; step j > 0 uses
        inputs[:, j−1] as its previous input); ``offset`` (B, n) in target units is added to
        every step's output (None: none). The offset is folded into the output bias once per
        call, so it costs nothing per step. ``input_offset`` (B, n) is added to every input,
        u(k−1) included (None: none): two adds per call.

        Differentiable in ``inputs`` (and ``u_prev``, ``w_out``). This is the NMPC's hot
        path, so it is written for few, fused ops (tensors are tiny and per-op overhead
        dominates): everything that does not depend on the fed-back angles is formed once per
        call (the scaled hidden weights, the u and bias part of every step's
        pre-activation, (B, H, n·h)), so each of the H steps is one ``cat`` and one row-wise
        product (hidden pre-activation from θ(k+j), θ(k+j−1)), one ``tanh``, one
        ``linalg.vecdot`` (per-instance output layers) and two adds. With the previous u, the u
        part of all H steps is one ``cat`` and one row-wise product (:meth:`_input_map`). Every
        product is formed row by row (:mod:`nnmpc.linalg`), so a robot's prediction does not
        depend on how many robots share the batch.
        """
        if inputs.dim() != 3:
            raise ValueError(f"inputs must be (B, H, n), got {tuple(inputs.shape)}")
        n, horizon = self.n_joints, inputs.shape[1]
        batch = theta.shape[0]
        self._check(theta, theta_prev, inputs[:, 0] if horizon else theta, u_prev)
        if horizon == 0:
            return theta.new_zeros(batch, 0, n)
        v_off = self._offset_rows(input_offset, batch)
        if v_off is not None:
            inputs = inputs + v_off.unsqueeze(1)
            u_prev = None if u_prev is None else u_prev + v_off
        m12, c = self._input_part(inputs, u_prev)
        w_h, bias = self._instance_weights(batch)  # (I', n, h), (I', n)
        d = self._offset_rows(offset, batch)
        if d is not None:
            bias = bias + d  # (B or 1, n): the constant part of every step's output
        cur, prev = theta, theta_prev
        m_rows = m12.expand(batch, *m12.shape)  # one (1, 2n)·(2n, n·h) product per row
        outs = []
        for j in range(horizon):
            _, nxt = self._value_step(cur, prev, c[:, j], m_rows, w_h, bias)
            outs.append(nxt)
            prev, cur = cur, nxt
        return torch.stack(outs, dim=1)

    def _input_part(self, inputs: torch.Tensor, u_prev: torch.Tensor | None
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The fed-back angles' weights M (2n, n·h) and the input and bias part of every step's
        pre-activation, c (B, H, n·h), for inputs (B, H, n) (offsets applied) and u(k−1) (B, n)."""
        batch, horizon, n = inputs.shape
        m12, wv, wp, b = self._rollout_weights()
        assert m12 is not None and wv is not None and b is not None
        if wp is None and self.couples_inputs:
            return m12, rowwise_matmul(inputs, wv, b.reshape(-1))
        if wp is None:
            return m12, (inputs.unsqueeze(-1) * wv + b).reshape(batch, horizon, n * self.hidden)
        assert u_prev is not None  # _check enforces it
        g, c0 = self._input_map(horizon)
        seq = torch.cat([u_prev, inputs.reshape(batch, horizon * n)], 1)
        return m12, rowwise_matmul(seq, g, c0).view(batch, horizon, n * self.hidden)

    def _value_step(self, cur: torch.Tensor, prev: torch.Tensor, c_j: torch.Tensor, m_rows: torch.Tensor,
                    w_h: torch.Tensor, bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One step of the fed-back chain: from θ̂(k+j), θ̂(k+j−1) (B, n) and the step's input
        part c_j (B, n·h), the activations (B, n·h) and θ̂(k+j+1) (B, n); ``m_rows`` is M
        (2n, n·h) expanded to (B, 2n, n·h), so that each row is its own product (as
        :func:`nnmpc.linalg.rowwise_matmul` forms it, with one op). :meth:`rollout` and
        :meth:`rollout_jet` share it, so their values agree bit for bit."""
        pre = torch.baddbmm(c_j.unsqueeze(1), torch.cat([cur, prev], -1).unsqueeze(1), m_rows).squeeze(1)
        act = torch.tanh(pre)
        x = torch.linalg.vecdot(act.view(cur.shape[0], self.n_joints, self.hidden), w_h)  # (B, n)
        return act, x + (cur + bias if self.target == "increment" else bias)

    def rollout_jet(
        self,
        theta: torch.Tensor,
        theta_prev: torch.Tensor,
        inputs: torch.Tensor,
        d_inputs: torch.Tensor,
        u_prev: torch.Tensor | None = None,
        offset: torch.Tensor | None = None,
        input_offset: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`rollout` and its forward-mode derivative, without autograd.

        ``d_inputs`` (B or 1, H, n, d): the tangents of the inputs along d directions (e.g. the
        derivative of the held plan in the solver's decision variables); θ(k), θ(k−1),
        u(k−1) and the offsets are constants. Returns θ̂ (B, H, n) (the values of
        :meth:`rollout`) and ∂θ̂ (B, H, n, d).

        The values are :meth:`rollout`'s, computed by the same code (:meth:`_value_step`), so
        they agree bit for bit: a solver may evaluate values alone at some points and values
        with derivatives at others and take the same iterates. The tangents travel robot-major,
        (B, d, ·): the pre-activations are linear (one product per robot and step, of a shape B
        does not change: :func:`nnmpc.linalg.batched_matmul`), tanh' = 1 − tanh² scales them,
        and the output layer is a per-row dot product with each robot's output weights, so a
        robot's rows round the same in a campaign as alone. The input part of every step's
        pre-activation tangents is d_inputs @ G (:meth:`_input_map`), formed once per call.
        """
        if inputs.dim() != 3 or d_inputs.dim() != 4 or d_inputs.shape[1:3] != inputs.shape[1:]:
            raise ValueError(f"inputs (B, H, n) and d_inputs (B|1, H, n, d) expected, got "
                             f"{tuple(inputs.shape)} and {tuple(d_inputs.shape)}")
        n, h, horizon = self.n_joints, self.hidden, inputs.shape[1]
        batch, n_dir = theta.shape[0], d_inputs.shape[-1]
        self._check(theta, theta_prev, inputs[:, 0] if horizon else theta, u_prev)
        if horizon == 0:
            return theta.new_zeros(batch, 0, n), theta.new_zeros(batch, 0, n, n_dir)
        with torch.no_grad():
            v_off = self._offset_rows(input_offset, batch)
            if v_off is not None:
                inputs = inputs + v_off.unsqueeze(1)
                u_prev = None if u_prev is None else u_prev + v_off
            nh = n * h
            m12, c = self._input_part(inputs, u_prev)
            g, _ = self._input_map(horizon)
            # tangents of the input part (B', d, H, n·h), one product per row of d_inputs; u(k−1) is a constant
            dc = batched_matmul(d_inputs.reshape(-1, horizon * n, n_dir).transpose(1, 2),
                                g[n:]).view(-1, n_dir, horizon, nh)
            w_h, bias = self._instance_weights(batch)  # (I', n, h), (I', n)
            d_off = self._offset_rows(offset, batch)
            if d_off is not None:
                bias = bias + d_off
            w_rows = w_h.unsqueeze(1)  # (I', 1, n, h): every tangent row of a robot takes its output layer
            increment = self.target == "increment"
            cur, prev = theta, theta_prev
            d_cur = d_prev = theta.new_zeros(batch, n_dir, n)
            m_rows = m12.expand(batch, *m12.shape)
            outs, d_outs = [], []
            for j in range(horizon):
                act, nxt = self._value_step(cur, prev, c[:, j], m_rows, w_h, bias)
                # the tangents, robot-major (B, d, ·): each robot's product has a shape B does not change
                d_pre = (dc[:, :, j].expand(batch, n_dir, nh) if j == 0
                         else torch.baddbmm(dc[:, :, j].expand(batch, n_dir, nh), torch.cat([d_cur, d_prev], -1),
                                            m_rows))
                d_act = torch.ops.aten.tanh_backward(d_pre, act.unsqueeze(1).expand(batch, n_dir, nh))
                d_nxt = torch.linalg.vecdot(d_act.view(batch, n_dir, n, h), w_rows)  # (B, d, n)
                if increment:
                    d_nxt = d_nxt + d_cur
                outs.append(nxt)
                d_outs.append(d_nxt)
                prev, cur, d_prev, d_cur = cur, nxt, d_cur, d_nxt
            return torch.stack(outs, 1), torch.stack(d_outs, 1).transpose(2, 3)

    def extra_repr(self) -> str:
        return (
            f"n_joints={self.n_joints}, hidden={self.hidden}, target={self.target!r}, "
            f"inputs={self.inputs!r}, n_instances={self.n_instances}"
        )
