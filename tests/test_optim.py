"""RowAdam: the lazy Adam of sparse table gradients, against torch's Adam."""

from __future__ import annotations

import pytest
import torch

from ltcli.neus.optim import RowAdam


def _sparse(rows: list[int], vals: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    return torch.sparse_coo_tensor(torch.tensor([rows]), vals, shape, check_invariants=False)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_row_adam_with_every_row_touched_is_adam(dtype):
    g = torch.Generator().manual_seed(0)
    a = torch.randn(5, 3, dtype=dtype, generator=g)
    b = a.clone()
    pa, pb = torch.nn.Parameter(a), torch.nn.Parameter(b)
    ref = torch.optim.Adam([pa], lr=0.05, betas=(0.9, 0.99), eps=1e-15)
    opt = RowAdam([pb], lr=0.05, betas=(0.9, 0.99), eps=1e-15)
    for _ in range(6):
        grad = torch.randn(5, 3, dtype=dtype, generator=g)
        pa.grad = grad.clone()
        pb.grad = _sparse([0, 1, 2, 3, 4], grad.clone(), (5, 3))
        ref.step()
        opt.step()
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert torch.allclose(pa, pb, atol=tol)


def test_row_adam_moves_only_touched_rows_and_sums_repeated_ones():
    p = torch.nn.Parameter(torch.zeros(6, 2, dtype=torch.float64))
    opt = RowAdam([p], lr=0.1, betas=(0.9, 0.99), eps=1e-15)
    # row 4 appears twice (two lookups of one step): its gradient is their sum, 1.0 - 3.0 = -2.0
    p.grad = _sparse([1, 4, 4], torch.tensor([[0.5, -0.5], [1.0, 1.0], [-3.0, -3.0]], dtype=torch.float64), (6, 2))
    opt.step()
    # first Adam step: m = (1 - b1) g, v = (1 - b2) g^2, update = lr * sign(g) after bias correction
    expect = torch.zeros(6, 2, dtype=torch.float64)
    expect[1] = torch.tensor([-0.1, 0.1], dtype=torch.float64)
    expect[4] = 0.1
    assert torch.allclose(p.detach(), expect, atol=1e-12)
    st = opt.state[p]
    assert st["exp_avg"][[0, 2, 3, 5]].abs().sum() == 0 and st["exp_avg_sq"][[0, 2, 3, 5]].abs().sum() == 0
    # a second step on row 0 only leaves rows 1 and 4 (and their moments) as they were
    before, m_before = p.detach().clone(), st["exp_avg"].clone()
    p.grad = _sparse([0], torch.tensor([[1.0, 2.0]], dtype=torch.float64), (6, 2))
    opt.step()
    assert torch.equal(p.detach()[1:], before[1:]) and torch.equal(st["exp_avg"][1:], m_before[1:])
    # row 0's first moments, bias-corrected by the parameter's step count (2), as torch's SparseAdam
    step = 0.1 * (0.1 / (1 - 0.9 ** 2)) / (0.01 / (1 - 0.99 ** 2)) ** 0.5
    assert p.detach()[0].tolist() == pytest.approx([-step, -step], abs=1e-9)


def test_row_adam_rejects_dense_gradients():
    p = torch.nn.Parameter(torch.zeros(3, 2))
    p.grad = torch.ones(3, 2)
    with pytest.raises(ValueError, match="sparse"):
        RowAdam([p]).step()
