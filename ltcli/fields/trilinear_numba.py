"""Numba CPU kernels of :mod:`ltcli.fields.trilinear`: the same interpolant, value, spatial
gradient and table backward, computed point by point without (N, 8, C) intermediates.

Forward is parallel over points (each point independent, so deterministic). The backward
accumulates each touched table row in point order, so it is deterministic too and the same
floats for any thread count: the sparse-rows kernel is serial, the dense one parallel over
slabs of rows.
Arrays: ``table`` (Rx * Ry * Rz, C), ``u`` (N, 3) in the unit cube (clamped), float32 or float64;
``shape``: the nodes per axis (Rx, Ry, Rz), row ``(ix * Ry + iy) * Rz + iz``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(inline="always", cache=True)
def _axis(x, res):
    """One coordinate -> (cell index, fraction in the cell, d p / d x: res - 1 inside, 0 clamped)."""
    s = (res - 1.0) if (x >= 0.0 and x <= 1.0) else 0.0
    p = min(max(x, 0.0), 1.0) * (res - 1)
    i0 = min(np.floor(p), res - 2.0)
    return np.int64(i0), p - i0, s


@njit(inline="always", cache=True)
def _corner(j, cell, shape):
    """Corner j (bits dx dy dz) of ``cell`` (from :func:`_cell`): flat index, weight, d weight / d u
    (3 values)."""
    i0, i1, i2, f0, f1, f2, s0, s1, s2 = cell
    dx, dy, dz = (j >> 2) & 1, (j >> 1) & 1, j & 1
    wx, wy, wz = (f0 if dx else 1.0 - f0), (f1 if dy else 1.0 - f1), (f2 if dz else 1.0 - f2)
    sx, sy, sz = (1.0 if dx else -1.0), (1.0 if dy else -1.0), (1.0 if dz else -1.0)
    k = ((i0 + dx) * shape[1] + i1 + dy) * shape[2] + i2 + dz
    return k, wx * wy * wz, sx * wy * wz * s0, wx * sy * wz * s1, wx * wy * sz * s2


@njit(inline="always", cache=True)
def _cell(u, n, shape):
    """Point ``n`` of ``u`` -> its cell: (cell index, fraction, d p / d x) per axis (9 values)."""
    i0, f0, s0 = _axis(u[n, 0], shape[0])
    i1, f1, s1 = _axis(u[n, 1], shape[1])
    i2, f2, s2 = _axis(u[n, 2], shape[2])
    return i0, i1, i2, f0, f1, f2, s0, s1, s2


@njit(inline="always", cache=True)
def _table_coef(g_val, g_grad, n, c, w, gx, gy, gz, with_grad):
    """What a corner's table entry (channel ``c``) receives from point ``n``: its weight times the
    value's upstream gradient, plus its weight's spatial gradient times the gradient's."""
    acc = w * g_val[n, c]
    if with_grad:
        acc += gx * g_grad[n, c, 0] + gy * g_grad[n, c, 1] + gz * g_grad[n, c, 2]
    return acc


@njit(parallel=True, cache=True)
def trilerp_forward(table, shape, u, with_grad):
    """-> (val (N, C), grad (N, C, 3)); grad is (N, C, 0)-shaped when not ``with_grad``."""
    n_pts, c_dim = u.shape[0], table.shape[1]
    val = np.zeros((n_pts, c_dim), table.dtype)
    grad = np.zeros((n_pts, c_dim, 3 if with_grad else 0), table.dtype)
    for n in prange(n_pts):
        cell = _cell(u, n, shape)
        for j in range(8):
            k, w, gx, gy, gz = _corner(j, cell, shape)
            for c in range(c_dim):
                t = table[k, c]
                val[n, c] += w * t
                if with_grad:
                    grad[n, c, 0] += gx * t
                    grad[n, c, 1] += gy * t
                    grad[n, c, 2] += gz * t
    return val, grad


@njit(inline="always", cache=True)
def compact_row(slot, rows, n_rows, k):
    """Position of table row ``k`` in the compact list ``rows[:n_rows]``, appended when new
    (``slot`` (rows,) int32 maps rows to positions, -1: absent) -> (position, new n_rows)."""
    r = slot[k]
    if r < 0:
        r = n_rows
        slot[k] = r
        rows[r] = k
        n_rows += 1
    return r, n_rows


@njit(cache=True)
def trilerp_backward_rows(slot, shape, u, g_val, g_grad, with_grad):
    """Table gradient of ``sum g_val * val + sum g_grad * grad`` (g_val (N, C), g_grad (N, C, 3)
    used when ``with_grad``) on the rows it touches: -> (rows (K,) int64 in first-touch order,
    values (K, C)). ``slot`` (rows,) int32 scratch, all -1 on entry and on return."""
    n_pts, c_dim = u.shape[0], g_val.shape[1]
    rows = np.empty(8 * n_pts, np.int64)
    vals = np.zeros((8 * n_pts, c_dim), g_val.dtype)
    n_rows = 0
    for n in range(n_pts):
        cell = _cell(u, n, shape)
        for j in range(8):
            k, w, gx, gy, gz = _corner(j, cell, shape)
            r, n_rows = compact_row(slot, rows, n_rows, k)
            for c in range(c_dim):
                vals[r, c] += _table_coef(g_val, g_grad, n, c, w, gx, gy, gz, with_grad)
    for r in range(n_rows):
        slot[rows[r]] = -1
    return rows[:n_rows], vals[:n_rows]


@njit(cache=True)
def _slab_bounds(rx, u, n_parts):
    """Split the table's ``rx`` x-slabs (rows ``i * Ry * Rz .. (i + 1) * Ry * Rz``) into ``n_parts``
    contiguous ranges holding about equal numbers of the points' corners -> bounds (n_parts + 1,)
    int64 in slabs: part t owns slabs ``bounds[t] <= i < bounds[t + 1]``."""
    counts = np.zeros(rx, np.int64)
    for n in range(u.shape[0]):
        i0, _, _ = _axis(u[n, 0], rx)
        counts[i0] += 1
        counts[i0 + 1] += 1
    bounds = np.full(n_parts + 1, rx, np.int64)
    bounds[0] = 0
    total, acc, t = 2 * u.shape[0], 0, 1
    for i in range(rx):
        acc += counts[i]
        while t < n_parts and acc * n_parts >= t * total:
            bounds[t] = i + 1
            t += 1
    return bounds


@njit(parallel=True, cache=True)
def trilerp_backward_dense(d_table, shape, u, g_val, g_grad, with_grad, n_parts):
    """``d_table`` (Rx * Ry * Rz, C) += the table gradient of ``sum g_val * val + sum g_grad * grad``
    (as :func:`trilerp_backward_rows`, accumulated in place in the same point order, so the
    sums are the same floats as that kernel's rows scattered into zeros).

    Parallel over ``n_parts`` ranges of x-slabs of the table (:func:`_slab_bounds`; one per
    thread): each part walks all points in order and adds only the corners in its slabs, so every
    row still sums its terms in point order and the result does not depend on ``n_parts``."""
    n_pts, c_dim = u.shape[0], g_val.shape[1]
    bounds = _slab_bounds(shape[0], u, n_parts)
    for t in prange(n_parts):
        lo, hi = bounds[t], bounds[t + 1]
        for n in range(n_pts):
            i0, _, _ = _axis(u[n, 0], shape[0])
            if i0 + 1 < lo or i0 >= hi:
                continue
            cell = _cell(u, n, shape)
            for j in range(8):
                if not (lo <= i0 + ((j >> 2) & 1) < hi):
                    continue
                k, w, gx, gy, gz = _corner(j, cell, shape)
                for c in range(c_dim):
                    d_table[k, c] += _table_coef(g_val, g_grad, n, c, w, gx, gy, gz, with_grad)
