"""Trilinear interpolation in a dense grid, with its analytic spatial gradient.

The grid is a flat table (Rx * Ry * Rz, C) indexed ``(ix * Ry + iy) * Rz + iz`` over node
positions ``u_a = i_a / (R_a - 1)`` of the unit cube (``res``: R for a cube of R^3 nodes, or the
nodes per axis (Rx, Ry, Rz)). Value and spatial gradient are both linear in the 8
corner values, ``val = sum_k w_k T[i_k]`` and ``grad = sum_k dw_k T[i_k]``, so one custom
autograd function returns both and its backward is a single index-add of
``w_k * dL/dval + dw_k . dL/dgrad`` into the table (dense, or sparse over the touched rows): the
eikonal loss and normal-dependent terms train the table with first-order autograd only (no double
backward, unlike ``grid_sample``), and the autograd graph holds one node per lookup instead of
dozens.
Query points get no gradient (they are samples on rays, not parameters).
"""

from __future__ import annotations

import numba
import numpy as np
import torch

_BITS = torch.tensor([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)])   # (8, 3)

Resolution = int | tuple[int, int, int]


def grid_shape(res: Resolution) -> tuple[int, int, int]:
    """Nodes per axis (Rx, Ry, Rz) of a grid given as R (a cube of R^3 nodes) or as (Rx, Ry, Rz);
    at least 2 per axis."""
    shape = (int(res),) * 3 if isinstance(res, (int, np.integer)) else tuple(int(r) for r in res)
    if len(shape) != 3 or min(shape) < 2:
        raise ValueError(f"a trilinear grid needs 3 axes of at least 2 nodes, got {res}")
    return shape


def corner_offsets(shape: tuple[int, int, int], device: torch.device) -> torch.Tensor:
    """Flat-index offsets (8,) of the cell corners, ordered (dx, dy, dz) in binary 000..111."""
    d = _BITS.to(device)
    return (d[:, 0] * shape[1] + d[:, 1]) * shape[2] + d[:, 2]


def corner_weights(res: Resolution, u: torch.Tensor, with_grad: bool
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Corner flat indices (N, 8), weights (N, 8) and d weights / d u (N, 8, 3) (or None) of
    the points ``u`` (N, 3) in the unit cube (clamped; zero derivative along a clamped axis)."""
    shape = grid_shape(res)
    u = u.detach()
    r = torch.tensor(shape, dtype=u.dtype, device=u.device)
    p = u.clamp(0.0, 1.0) * (r - 1)
    i0 = torch.minimum(p.floor(), r - 2)
    f = p - i0
    i0 = i0.long()
    idx = ((i0[:, 0] * shape[1] + i0[:, 1]) * shape[2] + i0[:, 2])[:, None] + corner_offsets(shape, u.device)[None, :]
    bits = _BITS.to(u.device, u.dtype)                                       # (8, 3)
    per_axis = torch.where(bits[None].bool(), f[:, None, :], 1.0 - f[:, None, :])   # (N, 8, 3)
    w = per_axis.prod(-1)
    if not with_grad:
        return idx, w, None
    sign = (2.0 * bits - 1.0)[None]                                          # d per_axis / d f
    inside = ((u >= 0.0) & (u <= 1.0)).to(u.dtype) * (r - 1)                  # (N, 3)
    a0, a1, a2 = per_axis.unbind(-1)
    dw = torch.stack([a1 * a2, a0 * a2, a0 * a1], -1) * sign * inside[:, None, :]
    return idx, w, dw


def _table_grad(rows: torch.Tensor, vals: torch.Tensor, shape: torch.Size, sparse: bool) -> torch.Tensor:
    """Rows (K,) and their gradient rows (K, C) (a row may repeat: its values add up) -> the table
    gradient ``shape`` (rows, C): a sparse COO tensor (K entries) or a dense one."""
    if sparse:
        return torch.sparse_coo_tensor(rows[None, :], vals, shape, check_invariants=False)
    return torch.zeros(shape, dtype=vals.dtype, device=vals.device).index_add_(0, rows, vals)


class _Trilerp(torch.autograd.Function):
    """(table (M, C), idx (N, 8), w (N, 8), dw (N, 8, 3) or None, sparse) -> (val (N, C), grad (N, C, 3))."""

    @staticmethod
    def forward(ctx, table, idx, w, dw, sparse):                              # noqa: D102
        corners = table.index_select(0, idx.reshape(-1)).view(idx.shape[0], 8, table.shape[1])
        val = torch.bmm(w[:, None, :], corners)[:, 0]                         # (N, C)
        grad = torch.bmm(corners.transpose(1, 2), dw) if dw is not None else None   # (N, C, 3)
        ctx.save_for_backward(idx, w, dw)
        ctx.table_shape, ctx.sparse = table.shape, sparse
        return val, grad

    @staticmethod
    def backward(ctx, g_val, g_grad):                                         # noqa: D102
        idx, w, dw = ctx.saved_tensors
        coef = w[:, :, None] * g_val[:, None, :]                              # (N, 8, C)
        if g_grad is not None and dw is not None:
            coef = coef + torch.bmm(dw, g_grad.transpose(1, 2))               # (N, 8, 3) x (N, 3, C)
        d_table = _table_grad(idx.reshape(-1), coef.reshape(-1, ctx.table_shape[1]), ctx.table_shape, ctx.sparse)
        return d_table, None, None, None, None


_SLOTS: dict[int, np.ndarray] = {}


def row_slot(n_rows: int) -> np.ndarray:
    """Row-slot scratch (n_rows,) int32 for the Numba kernels that merge repeated table rows
    (all -1 between calls), one per table size, shared by every table of that size."""
    if n_rows not in _SLOTS:
        _SLOTS[n_rows] = np.full(n_rows, -1, np.int32)
    return _SLOTS[n_rows]


class _TrilerpNumba(torch.autograd.Function):
    """CPU path of :class:`_Trilerp` through the Numba kernels (same outputs and backward)."""

    @staticmethod
    def forward(ctx, table, shape, u, with_grad, sparse):                    # noqa: D102
        from ltcli.fields.trilinear_numba import trilerp_forward
        u = u.detach().to(table.dtype).contiguous()
        val, grad = trilerp_forward(table.detach().numpy(), shape, u.numpy(), with_grad)
        ctx.save_for_backward(u)
        ctx.shape, ctx.with_grad, ctx.table_shape, ctx.sparse = shape, with_grad, table.shape, sparse
        return torch.from_numpy(val), (torch.from_numpy(grad) if with_grad else None)

    @staticmethod
    def backward(ctx, g_val, g_grad):                                         # noqa: D102
        from ltcli.fields.trilinear_numba import trilerp_backward_dense, trilerp_backward_rows
        (u,) = ctx.saved_tensors
        c_dim = ctx.table_shape[1]
        g_val = torch.zeros(u.shape[0], c_dim, dtype=u.dtype) if g_val is None else g_val
        use_grad = ctx.with_grad and g_grad is not None
        gv = g_val.contiguous().numpy()
        gg = g_grad.contiguous().numpy() if use_grad else np.zeros((1, 1, 3), dtype=gv.dtype)
        if ctx.sparse:
            rows, vals = trilerp_backward_rows(row_slot(ctx.table_shape[0]), ctx.shape, u.numpy(), gv, gg, use_grad)
            d_table = _table_grad(torch.from_numpy(rows), torch.from_numpy(vals), ctx.table_shape, True)
            return d_table, None, None, None, None
        d_table = torch.zeros(ctx.table_shape, dtype=u.dtype)
        trilerp_backward_dense(d_table.numpy(), ctx.shape, u.numpy(), gv, gg, use_grad, numba.get_num_threads())
        return d_table, None, None, None, None


def trilerp(table: torch.Tensor, res: Resolution, u: torch.Tensor, *, with_grad: bool, sparse: bool = False,
            backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor | None]:
    """Interpolate ``table`` (Rx * Ry * Rz, C) at ``u`` (N, 3) in the unit cube (clamped);
    ``res``: R (a cube) or (Rx, Ry, Rz).

    Returns (values (N, C), d values / d u (N, C, 3) or None). Outside the cube the value is the
    clamped one and the gradient along a clamped axis is 0. Differentiable w.r.t. ``table``;
    with ``sparse`` its gradient is a sparse COO tensor holding only the touched rows (as
    ``nn.Embedding(sparse=True)``), for tables too large to update densely every step.
    ``backend``: "numba" (CPU kernels, ~10x faster), "torch" (any device), "auto" (numba for
    contiguous CPU float tables)."""
    shape = grid_shape(res)
    if table.shape[0] != shape[0] * shape[1] * shape[2]:
        raise ValueError(f"a table of {table.shape[0]} rows is no grid of {shape} nodes")
    if backend == "auto":
        backend = "numba" if table.device.type == "cpu" and table.is_contiguous() else "torch"
    if backend == "numba":
        return _TrilerpNumba.apply(table, shape, u, bool(with_grad), bool(sparse))
    idx, w, dw = corner_weights(shape, u, with_grad)
    val, grad = _Trilerp.apply(table, idx, w.to(table.dtype), None if dw is None else dw.to(table.dtype), bool(sparse))
    return val, grad
