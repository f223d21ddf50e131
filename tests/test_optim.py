"""RowAdam: the lazy Adam of sparse table gradients, against torch's Adam; the moment guard."""

from __future__ import annotations

import pytest
import torch

from ltcli.neus.optim import MOMENT_GUARD_EVERY, RowAdam, zero_vanishing_moments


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


def _subnormals(opt: torch.optim.Optimizer) -> int:
    tiny = torch.finfo(torch.float32).tiny
    return sum(int(((t != 0) & (t.abs() < tiny)).sum()) for st in opt.state.values()
               for t in (st["exp_avg"], st["exp_avg_sq"]))


def test_zeroing_vanishing_moments_keeps_adam_out_of_subnormals_and_on_its_trajectory():
    """A table whose rows 10.. get a gradient only at the first step (as grid rows no ray touches
    any more): plain fused Adam's first moments decay (x 0.9 per step) into the subnormal range
    within 900 steps; with the guard every MOMENT_GUARD_EVERY steps no moment is ever subnormal,
    and the parameters end where plain Adam puts them (the zeroed values move nothing)."""
    g = torch.Generator().manual_seed(4)
    start = torch.randn(200, 8, generator=g)
    grads = [torch.randn(200, 8, generator=g) * 1e-3] + [
        torch.cat([torch.randn(10, 8, generator=g) * 1e-3, torch.zeros(190, 8)]) for _ in range(900)]
    params, seen = [], []
    for guard in (False, True):
        p = torch.nn.Parameter(start.clone())
        opt = torch.optim.Adam([p], lr=0.01, betas=(0.9, 0.99), eps=1e-15, fused=True)
        most = 0
        for step, grad in enumerate(grads, 1):
            p.grad = grad.clone()
            opt.step()
            if guard and step % MOMENT_GUARD_EVERY == 0:
                zero_vanishing_moments(opt)
            most = max(most, _subnormals(opt))
        params.append(p.detach())
        seen.append(most)
    assert seen[0] > 1000 and seen[1] == 0
    assert torch.allclose(params[0], params[1], rtol=0.0, atol=1e-9)
