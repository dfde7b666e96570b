"""Row-invariant matrix products (nnmpc/linalg.py): a row's result does not depend on how many
rows share the product. This is the property that makes robot b of a campaign compute what its
single run computes, whatever BLAS torch ships; a plain ``addmm`` does not have it (its rows
depend on the row count with MKL on AMD and Intel CPUs)."""

from __future__ import annotations

import pytest
import torch

from nnmpc.linalg import batched_matmul, rowwise_matmul

#: (K, N): the joint MLPs' pre-activation maps (2n → n·h for n = 4, 6, 7, h = 10), an input map
#: over a horizon ((H+1)·n → H·n·h), the object forecaster's hidden layer (6 → 10)
SHAPES = [(8, 40), (12, 60), (14, 70), (24, 200), (6, 10), (7, 1)]
COUNTS = (1, 2, 3, 4, 5, 7, 8, 16, 33, 64)


def _data(k: int, n: int, rows: int = 64, per: int = 1):
    g = torch.Generator().manual_seed(k * 1000 + n)
    x = torch.randn(rows, per, k, generator=g, dtype=torch.float64)
    w = torch.randn(k, n, generator=g, dtype=torch.float64)
    c = torch.randn(rows, per, n, generator=g, dtype=torch.float64)
    return x, w, c


@pytest.mark.parametrize(("k", "n"), SHAPES)
def test_a_row_is_the_same_whatever_the_row_count(k, n):
    x, w, c = _data(k, n)
    x2, c2 = x[:, 0], c[:, 0]
    full, full_bias = rowwise_matmul(x2, w), rowwise_matmul(x2, w, c2)
    for m in COUNTS:
        assert torch.equal(rowwise_matmul(x2[:m], w), full[:m]), m
        assert torch.equal(rowwise_matmul(x2[:m], w, c2[:m]), full_bias[:m]), m
    for r in (0, 5, 63):  # a row alone, at another place in memory
        alone = x2[r].clone().unsqueeze(0)
        assert torch.equal(rowwise_matmul(alone, w, c2[r:r + 1].clone()), full_bias[r:r + 1])


@pytest.mark.parametrize(("k", "n"), SHAPES[:4])
def test_a_robots_block_is_the_same_whatever_the_robot_count(k, n):
    """(1 + d) rows per robot, as the joint MLP's jet has them (d = 8 and 21 directions)."""
    for per in (9, 22):
        x, w, c = _data(k, n, rows=16, per=per)
        full = batched_matmul(x, w, c)
        for m in (1, 2, 3, 5, 16):
            assert torch.equal(batched_matmul(x[:m], w, c[:m]), full[:m]), (per, m)
        assert torch.equal(batched_matmul(x[3:4].clone(), w, c[3:4].clone()), full[3:4])


def test_values_are_the_matrix_product():
    x, w, c = _data(14, 70, rows=5, per=3)
    torch.testing.assert_close(batched_matmul(x, w, c), c + x @ w, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(batched_matmul(x, w), x @ w, rtol=1e-13, atol=1e-13)
    y = x.view(15, 14)
    torch.testing.assert_close(rowwise_matmul(y, w, c.view(15, 70)[0]), c.view(15, 70)[0] + y @ w,
                               rtol=1e-13, atol=1e-13)
    # leading dimensions are kept (the object forecaster's (robots, objects, features))
    assert rowwise_matmul(x, w).shape == (5, 3, 70)

