"""Batch-invariant BLAS: robot b of a campaign computes what a single run computes, bit for bit.

MKL (torch's CPU BLAS on x86) picks its GEMM kernel by matrix size. A row of a (B, K) @ (K, N)
product with a bias (``addmm``, as the joint predictor's rollout forms it) or with a transposed
operand (as autograd's backward forms them) then differs in the last bits between B ≤ 2 or 3 rows
and more. Measured here: a B = 3 campaign's robots left their single runs at 4e-16 rad in the
first predicted horizon; through the NMPC solver's iteration cap and its trust-region decisions
this grew to 1e-4 V in the inputs within 12 samples.

MKL's strict conditional numerical reproducibility mode (``MKL_CBWR=AUTO,STRICT``) computes every
row the same way whatever the number of rows (and keeps the CPU's fastest code path; measured
here at the speed of the default). MKL reads the variable at its first BLAS call, not at
``import torch``, so :func:`request_batch_invariance` sets it (unless the user set ``MKL_CBWR``)
at the entry points (``nnmpc-run``, :func:`nnmpc.run`, :func:`~nnmpc.sim.closed_loop.run_closed_loop`)
and :func:`batch_invariant` checks that it took effect (it cannot once BLAS has run in the process).
"""

from __future__ import annotations

import functools
import logging
import os

import torch

__all__ = ["MKL_MODE", "batch_invariant", "request_batch_invariance", "warn_if_not_batch_invariant"]

log = logging.getLogger(__name__)

#: the MKL conditional numerical reproducibility mode asked for
MKL_MODE = "AUTO,STRICT"


def request_batch_invariance() -> None:
    """Ask MKL for :data:`MKL_MODE` unless ``MKL_CBWR`` is set (takes effect only before the
    process's first BLAS call)."""
    os.environ.setdefault("MKL_CBWR", MKL_MODE)


@functools.lru_cache(maxsize=1)
def batch_invariant() -> bool:
    """Whether rows of a matrix product are computed alike for 1 and for many rows here (an
    ``addmm`` and a product with a transposed operand, float64, with 1, 2, 3 and 8 rows)."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(8, 24, generator=g, dtype=torch.float64)
    b = torch.randn(24, 40, generator=g, dtype=torch.float64)
    bt = torch.randn(40, 24, generator=g, dtype=torch.float64).t()
    c = torch.randn(40, generator=g, dtype=torch.float64)
    with torch.no_grad():
        full, full_t = torch.addmm(c, a, b), a @ bt
        return all(torch.equal(torch.addmm(c, a[:m], b), full[:m]) and torch.equal(a[:m] @ bt, full_t[:m])
                   for m in (1, 2, 3))


def warn_if_not_batch_invariant() -> bool:
    """Log once that a campaign's robots may differ from their single runs in the last bits when
    :func:`batch_invariant` is False; returns it."""
    ok = batch_invariant()
    if not ok and not getattr(warn_if_not_batch_invariant, "warned", False):
        warn_if_not_batch_invariant.warned = True  # type: ignore[attr-defined]
        log.warning("BLAS here computes a matrix row differently for 1 and for several rows: robot b of a "
                    "campaign may differ from its single run in the last bits (and then more). With MKL, set "
                    "MKL_CBWR=%s in the environment before Python starts (MKL_CBWR=%r now)", MKL_MODE,
                    os.environ.get("MKL_CBWR"))
    return ok
