"""Small batched linear algebra with two lowerings.

Eager mode uses torch's matmul/solve (fewest dispatched ops: best for small batches). Under
``torch.compile`` the same calls lower to broadcast multiply-adds and an unrolled Cholesky
solve, which inductor fuses into a few loops (best for large batches of tiny matrices, where
per-matrix BLAS/LAPACK calls dominate).
"""

from __future__ import annotations

import torch


def _compiling() -> bool:
    return bool(torch.compiler.is_compiling())


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for (..., m, k) and (..., k, p)."""
    if _compiling():
        return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)
    return a @ b


def mv(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """a @ v for (..., m, k) and (..., k) → (..., m), as a broadcast multiply and a sum (fewer
    dispatched ops than a batched matmul with its reshapes, and fused when compiled)."""
    return (a * v[..., None, :]).sum(-1)


def spd_solve(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve A x = b for symmetric positive definite A (..., n, n), b (..., n)."""
    if not _compiling():
        return torch.linalg.solve(A, b)
    n = A.shape[-1]
    L: list[list[torch.Tensor]] = [[A[..., 0, 0]] * n for _ in range(n)]
    for j in range(n):
        s = A[..., j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = torch.sqrt(s)
        for i in range(j + 1, n):
            s = A[..., i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    y: list[torch.Tensor] = []
    for i in range(n):
        s = b[..., i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y.append(s / L[i][i])
    x: list[torch.Tensor] = [y[0]] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s / L[i][i]
    return torch.stack(x, -1)
