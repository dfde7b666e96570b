"""Matrix products whose rows do not depend on how many rows there are.

A campaign stacks B robots' rows into one tensor, and robot b must compute what its single run
computes. A plain ``(R, K) @ (K, N)`` product does not promise that: BLAS libraries choose their
kernel, blocking and remainder paths by the number of rows R, so row r of an R-row product may
differ in the last bits from the same row computed alone (measured with torch 2.13's MKL 2024.2
on AMD EPYC: the rows of 1-, 2-, 3- and 5-row ``addmm`` products differ from the same rows of an
8-row one, under every ``MKL_CBWR`` mode). Through the NMPC solver's iteration cap and its
accept/reject decisions such last-bit differences grow to visible ones within a few samples.

The functions here form such products as a batch of fixed-shape matrix products, one per
robot (:func:`batched_matmul`: each robot's ``(r, K) @ (K, N)`` with r fixed by the problem's
shape, never by B) or one per row (:func:`rowwise_matmul`). Each batch entry is one product of
a shape that B does not change, so the same kernel computes it in a campaign and alone, on any
BLAS. ``tests/test_linalg.py`` checks this for 1…64 rows with the library torch ships, and the
campaign tests check the consequence (robot b equals its single run bit for bit); see
docs/model.md#batch-equivalence.
"""

from __future__ import annotations

import torch

__all__ = ["batched_matmul", "rowwise_matmul"]


def batched_matmul(x: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``bias + x @ w`` for x (B, r, K) and a shared w (K, N): B products of shape (r, K)·(K, N).

    bias: broadcastable to (B, r, N), or None. Returns (B, r, N). Entry b depends only on
    x[b], w and bias[b], whatever B is.
    """
    batch = x.shape[0]
    we = w.expand(batch, *w.shape)
    if bias is None:
        return torch.bmm(x, we)
    return torch.baddbmm(bias.expand(batch, x.shape[1], w.shape[1]), x, we)


def rowwise_matmul(x: torch.Tensor, w: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``bias + x @ w`` for x (..., K) and w (K, N), each row of x its own (1, K)·(K, N) product.

    bias: broadcastable to (..., N), or None. Returns (..., N). A row's result depends only on
    that row, w and its bias, not on how many rows x has.
    """
    lead, k = x.shape[:-1], x.shape[-1]
    rows = x.reshape(-1, 1, k)
    b = None if bias is None else bias.expand(*lead, w.shape[1]).reshape(-1, 1, w.shape[1])
    return batched_matmul(rows, w, b).reshape(*lead, w.shape[1])
