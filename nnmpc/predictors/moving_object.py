"""Forecasters for moving objects (obstacles, target): docs/model.md#object-predictors, paper eq. [16].

Every forecaster is fed one measurement per sample, ``update(positions)`` with positions
(B, n_obj, 3) metres (B independent worlds, n_obj objects), and forecasts the next ``horizon``
positions, ``forecast(horizon) -> (B, horizon, n_obj, 3)``, by feeding its one-step predictions
back. A measurement row containing NaN is a missing measurement: the forecaster coasts on its
own one-step prediction for that object (and, for the NN, adds no training pair built from a
coasted position). Objects are independent throughout.

- :class:`NNObjectPredictor`: the paper's per-object MLP s(k+1) = f(s(k), s(k−1), s(k−2)),
  9 inputs → ``hidden`` tanh units → 3, whose hidden layer is random and fixed (seeded) and
  whose output layer is refitted by ridge least squares over the last ``window`` (N = 100)
  input/output pairs at every sample. Inputs are taken relative to s(k) and the output is the
  displacement s(k+1) − s(k) (allowed by docs/model.md#object-predictors): the predictor is then translation invariant
  and its inputs are small, well-scaled numbers. Because s(k) − s(k) = 0, three of the nine
  inputs are identically zero and their hidden weights are dropped: the hidden layer acts on the
  six numbers ((s(k−1) − s(k)) / σ, (s(k−2) − s(k)) / σ), σ = ``input_scale`` metres. The pairs
  live in a ring buffer of fixed size, so the per-sample cost (one (11×N)(N×11) product and one
  11×11 Cholesky solve per object) does not grow with time. Until ``min_pairs`` pairs exist it
  falls back to constant velocity.
- :class:`ConstantVelocityPredictor`, :class:`ConstantAccelerationPredictor`: the baselines.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from typing import Annotated

import torch

from nnmpc.linalg import rowwise_matmul
from nnmpc.params import checked, ge, gt, int_ge

log = logging.getLogger(__name__)

_LAGS = 3  # s(k), s(k−1), s(k−2): the paper's inputs [16]


class ObjectPredictor(ABC):
    """Common machinery: a per-object history of the last positions, missing-data coasting.

    Internal state is float64, shape (B, n_obj, …). The batch shape is fixed by the first
    ``update`` after construction or :meth:`reset`.

    Attributes:
        history: (B, n_obj, 3, 3) last three positions s(k), s(k−1), s(k−2), newest first;
            entries beyond ``count`` are NaN.
        count: (B, n_obj) number of valid history entries (measured or coasted), ≤ 3.
        measured: (B, n_obj, 3) whether each history entry was measured (not coasted).
    """

    history_len: int = _LAGS

    def __init__(self) -> None:
        self.history: torch.Tensor | None = None
        self.count: torch.Tensor | None = None
        self.measured: torch.Tensor | None = None
        self.n_samples = 0

    def reset(self) -> None:
        """Forget all measurements (and fitted models)."""
        self.history = None
        self.count = None
        self.measured = None
        self.n_samples = 0

    @property
    def batch_shape(self) -> tuple[int, int] | None:
        """(B, n_obj) once the first measurement arrived, else None."""
        return None if self.history is None else (self.history.shape[0], self.history.shape[1])

    def _init_state(self, b: int, n_obj: int, device: torch.device) -> None:
        f64 = torch.float64
        self.history = torch.full(
            (b, n_obj, self.history_len, 3), float("nan"), dtype=f64, device=device
        )
        self.count = torch.zeros(b, n_obj, dtype=torch.int64, device=device)
        self.measured = torch.zeros(b, n_obj, self.history_len, dtype=torch.bool, device=device)

    @abstractmethod
    def _next(self, history: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        """One-step prediction s(k+1) (B, n_obj, 3) from history (B, n_obj, ≥3, 3), count."""

    def _after_update(self) -> None:  # noqa: B027 - optional hook
        """Hook run after each history shift (the NN refits here)."""

    def update(self, positions: torch.Tensor) -> None:
        """Take the measurement s(k): positions (B, n_obj, 3) m; NaN rows mean "not measured"."""
        if positions.dim() != 3 or positions.shape[-1] != 3:
            raise ValueError(f"positions must be (B, n_obj, 3), got {tuple(positions.shape)}")
        pos = positions.detach().to(torch.float64)
        if self.history is None:
            self._init_state(pos.shape[0], pos.shape[1], pos.device)
        elif pos.shape[:2] != self.history.shape[:2]:
            raise ValueError(
                f"positions batch {tuple(pos.shape[:2])} differs from the first update's "
                f"{tuple(self.history.shape[:2])}; call reset() to change it"
            )
        assert self.history is not None and self.count is not None and self.measured is not None
        meas = torch.isfinite(pos).all(-1)  # (B, n_obj)
        if not bool(meas.all()):
            coast = self._next(self.history, self.count)
            pos = torch.where(meas.unsqueeze(-1), pos, coast)
            log.debug("object predictor: %d missing measurements, coasting", int((~meas).sum()))
        known = meas | (self.count > 0)
        self._before_shift(pos, meas)
        self.history = torch.cat([pos.unsqueeze(2), self.history[:, :, :-1]], dim=2)
        self.measured = torch.cat([meas.unsqueeze(2), self.measured[:, :, :-1]], dim=2)
        self.count = torch.where(known, (self.count + 1).clamp(max=self.history_len), self.count)
        self.n_samples += 1
        self._after_update()

    def _before_shift(self, pos: torch.Tensor, meas: torch.Tensor) -> None:  # noqa: B027
        """Hook run with the new position s(k) before it enters the history."""

    def forecast(self, horizon: int) -> torch.Tensor:
        """ŝ(k+1..k+horizon) (B, horizon, n_obj, 3) m, feeding one-step predictions back.

        Objects with no measurement yet forecast NaN; with one, they stay put.
        """
        if self.history is None or self.count is None:
            raise RuntimeError("forecast() before the first update()")
        if horizon < 0:
            raise ValueError(f"horizon must be >= 0, got {horizon}")
        hist, count = self.history, self.count
        outs = []
        for _ in range(horizon):
            nxt = self._next(hist, count)
            outs.append(nxt)
            hist = torch.cat([nxt.unsqueeze(2), hist[:, :, :-1]], dim=2)
            count = torch.where(count > 0, (count + 1).clamp(max=self.history_len), count)
        if not outs:
            return hist.new_zeros(hist.shape[0], 0, hist.shape[1], 3)
        return torch.stack(outs, dim=1)


def _cv_next(history: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    """Constant velocity: s(k+1) = 2 s(k) − s(k−1); s(k) with one sample; NaN with none."""
    s0, s1 = history[:, :, 0], history[:, :, 1]
    cv = 2 * s0 - s1
    return torch.where((count >= 2).unsqueeze(-1), cv, s0)


class ConstantVelocityPredictor(ObjectPredictor):
    """ŝ(k+j) = s(k) + j (s(k) − s(k−1)) (baseline)."""

    def _next(self, history: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        return _cv_next(history, count)


class ConstantAccelerationPredictor(ObjectPredictor):
    """ŝ(k+1) = 3 s(k) − 3 s(k−1) + s(k−2), i.e. ŝ(k+j) = s(k) + j v + j(j+1)/2 a with
    v = s(k) − s(k−1), a = s(k) − 2 s(k−1) + s(k−2) (baseline); constant velocity until three
    samples exist."""

    def _next(self, history: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        s0, s1, s2 = history[:, :, 0], history[:, :, 1], history[:, :, 2]
        ca = 3 * s0 - 3 * s1 + s2
        return torch.where((count >= 3).unsqueeze(-1), ca, _cv_next(history, count))


class NNObjectPredictor(ObjectPredictor):
    """Paper eq. [16]: per-object MLP (9 → hidden tanh → 3), output layer refitted by sliding-window
    least squares at every sample (docs/model.md#object-predictors). See the module docstring for the input encoding.

    Args:
        window: N, the number of most recent input/output pairs fitted (100 in the paper).
        hidden: hidden tanh units (10).
        input_scale: σ in metres; the relative inputs are divided by it.
        weight_gain: hidden weights ~ N(0, weight_gain² / 6) (on the scaled inputs).
        bias_gain: hidden biases ~ U(−bias_gain, bias_gain).
        ridge: ridge ρ added to the normal equations' diagonal, (ΦᵀΦ + ρ I) W = Φᵀ Y; Φ rows are
            bounded (|tanh| ≤ 1), so a fixed ρ is a fixed relative regularisation.
        min_pairs: pairs needed before the NN replaces constant velocity (≥ 1).
        seed: seed of the fixed random hidden layer (the same for every object).

    Attributes (after updates; M = B·n_obj flattened objects):
        weights: (B, n_obj, hidden+1, 3) fitted output layers (bias row last).
        n_pairs: (B, n_obj) pairs in the window (≤ window).
        last_fit_rows: rows of Φ entering the last fit per object (= window once full).
    """

    @checked("object_predictor.")
    def __init__(
        self,
        window: Annotated[int, int_ge(3, "(pairs in the least-squares window)")] = 100,
        hidden: Annotated[int, int_ge(1)] = 10,
        input_scale: Annotated[float, gt(0, "m")] = 0.3,
        weight_gain: float = 1.0,
        bias_gain: float = 0.0,
        ridge: Annotated[float, ge(0)] = 1e-7,
        min_pairs: Annotated[int, int_ge(1)] = 20,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if min_pairs > window:
            raise ValueError(f"min_pairs ({min_pairs}) cannot exceed window ({window})")
        self.window = window
        self.hidden = hidden
        self.input_scale = float(input_scale)
        self.ridge = float(ridge)
        self.min_pairs = min_pairs
        g = torch.Generator().manual_seed(seed)
        n_in = 2 * 3
        self.w_hidden = torch.randn(n_in, hidden, generator=g, dtype=torch.float64) * (
            weight_gain / n_in**0.5
        )
        self.b_hidden = (torch.rand(hidden, generator=g, dtype=torch.float64) * 2 - 1) * bias_gain
        self.weights: torch.Tensor | None = None
        self.n_pairs: torch.Tensor | None = None
        self.last_fit_rows = 0
        self._phi: torch.Tensor | None = None
        self._y: torch.Tensor | None = None
        self._ptr: torch.Tensor | None = None

    def reset(self) -> None:
        super().reset()
        self.weights = None
        self.n_pairs = None
        self.last_fit_rows = 0
        self._phi = self._y = self._ptr = None

    def _init_state(self, b: int, n_obj: int, device: torch.device) -> None:
        super()._init_state(b, n_obj, device)
        f64, s = torch.float64, self.hidden + 1
        self.w_hidden = self.w_hidden.to(device)
        self.b_hidden = self.b_hidden.to(device)
        self._phi = torch.zeros(b, n_obj, self.window, s, dtype=f64, device=device)
        self._y = torch.zeros(b, n_obj, self.window, 3, dtype=f64, device=device)
        self._ptr = torch.zeros(b, n_obj, dtype=torch.int64, device=device)
        self.n_pairs = torch.zeros(b, n_obj, dtype=torch.int64, device=device)
        self.weights = torch.zeros(b, n_obj, s, 3, dtype=f64, device=device)

    def features(self, history: torch.Tensor) -> torch.Tensor:
        """φ (..., hidden+1) of the inputs s(k), s(k−1), s(k−2) = history[..., 0:3, :] (m).

        φ = [tanh(z W + b), 1], z = ((s(k−1) − s(k)) / σ, (s(k−2) − s(k)) / σ) ∈ R^6.
        """
        h = history.to(torch.float64)
        rel = (h[..., 1:_LAGS, :] - h[..., :1, :]) / self.input_scale  # (..., 2, 3)
        z = rel.flatten(-2)
        act = torch.tanh(rowwise_matmul(z, self.w_hidden.to(z.device), self.b_hidden.to(z.device)))
        return torch.cat([act, torch.ones_like(act[..., :1])], dim=-1)

    def _next(self, history: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        cv = _cv_next(history, count)
        if self.weights is None or self.n_pairs is None:
            return cv
        phi = self.features(history[:, :, :_LAGS])
        nn_next = history[:, :, 0] + (phi.unsqueeze(-2) @ self.weights).squeeze(-2)
        use = (self.n_pairs >= self.min_pairs) & (count >= _LAGS)
        return torch.where(use.unsqueeze(-1), nn_next, cv)

    def _before_shift(self, pos: torch.Tensor, meas: torch.Tensor) -> None:
        """Add the pair (s(k−1), s(k−2), s(k−3)) → s(k) − s(k−1) where all four were measured."""
        assert self.history is not None and self.measured is not None
        assert self._phi is not None and self._y is not None and self._ptr is not None
        assert self.n_pairs is not None
        add = meas & self.measured[:, :, :_LAGS].all(-1)
        if not bool(add.any()):
            return
        phi = self.features(self.history[:, :, :_LAGS])  # inputs of sample k−1
        y = pos - self.history[:, :, 0]
        bi, oi = add.nonzero(as_tuple=True)
        slot = self._ptr[bi, oi]
        self._phi[bi, oi, slot] = phi[bi, oi]
        self._y[bi, oi, slot] = y[bi, oi]
        self._ptr[bi, oi] = (slot + 1) % self.window
        self.n_pairs[bi, oi] = (self.n_pairs[bi, oi] + 1).clamp(max=self.window)

    def _after_update(self) -> None:
        self._fit()

    def _fit(self) -> None:
        """Ridge LS over the window, all objects at once: (ΦᵀΦ + ρI) W = ΦᵀY (empty slots are 0)."""
        assert self._phi is not None and self._y is not None and self.n_pairs is not None
        b, n_obj, n, s = self._phi.shape
        phi = self._phi.reshape(b * n_obj, n, s)
        y = self._y.reshape(b * n_obj, n, 3)
        pt = phi.transpose(1, 2)
        gram = pt @ phi  # (M, s, s)
        gram.diagonal(dim1=-2, dim2=-1).add_(self.ridge if self.ridge > 0 else 0.0)
        rhs = pt @ y  # (M, s, 3)
        chol, info = torch.linalg.cholesky_ex(gram)
        if bool((info == 0).all()):
            w = torch.cholesky_solve(rhs, chol)
        else:  # singular (ρ = 0, too few or unexciting pairs): minimum-norm LS via SVD of Φ
            w = torch.linalg.pinv(phi) @ y
        self.weights = w.reshape(b, n_obj, s, 3)
        self.last_fit_rows = n
