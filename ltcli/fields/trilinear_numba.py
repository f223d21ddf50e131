"""Numba CPU kernels of :mod:`ltcli.fields.trilinear`: the same interpolant, value, spatial
gradient and table backward, computed point by point without (N, 8, C) intermediates.

Forward is parallel over points (each point independent, so deterministic). The backward
accumulates each touched table row in point order, so it is deterministic too and the same
floats for any thread count: the sparse-rows kernel is serial, the dense one parallel over
slabs of rows.
Arrays: ``table`` (Rx * Ry * Rz, C), ``u`` (N, 3) in the unit cube (clamped), float32 or float64
(one type for all; the arithmetic stays in it); ``shape``: the nodes per axis (Rx, Ry, Rz), row
``(ix * Ry + iy) * Rz + iz``. The 8 corners of a cell are ordered by the bits (dx, dy, dz) of
0..7, and the interpolant is evaluated as nested lerps (z, then y, then x).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(inline="always", cache=True)
def _axis(x, top, zero, one):
    """One coordinate -> (cell index, fraction in the cell, d p / d x: ``top`` = res - 1 inside,
    0 clamped), all but the index in the float type of ``top``."""
    s = top if (x >= zero and x <= one) else zero
    p = min(max(x, zero), one) * top
    f = min(np.floor(p), top - one)
    return np.int64(f), p - f, s


@njit(inline="always", cache=True)
def _cell(u, n, shape, tops, zero, one):
    """Point ``n`` of ``u`` -> (first corner's row, fractions fx fy fz, d p / d x per axis sx sy sz)."""
    ix, fx, sx = _axis(u[n, 0], tops[0], zero, one)
    iy, fy, sy = _axis(u[n, 1], tops[1], zero, one)
    iz, fz, sz = _axis(u[n, 2], tops[2], zero, one)
    return (ix * shape[1] + iy) * shape[2] + iz, fx, fy, fz, sx, sy, sz


@njit(inline="always", cache=True)
def _constants(shape, dtype_of):
    """(res - 1 per axis (3,), 0, 1) in the float type of the array ``dtype_of``."""
    tops = np.array([shape[0] - 1, shape[1] - 1, shape[2] - 1], dtype_of.dtype)
    one = np.ones(1, dtype_of.dtype)[0]
    return tops, one - one, one


@njit(inline="always", cache=True)
def _coef(wx, wy, wz, px, py, pz, gv, hx, hy, hz):
    """A corner's table gradient from one point and channel: its weight ``wx wy wz`` times the
    value's upstream gradient ``gv``, plus its weight's spatial gradient (signs ``p*``; the
    d p / d x factors are folded into ``h*``) dotted with the gradient's upstream ``h``."""
    return wx * wy * wz * gv + px * wy * wz * hx + py * wx * wz * hy + pz * wx * wy * hz


@njit(inline="always", cache=True)
def _corner_coefs(fx, fy, fz, gv, hx, hy, hz, one):
    """The 8 corners' :func:`_coef` (corner order (dx, dy, dz))."""
    ax, ay, az, m = one - fx, one - fy, one - fz, -one
    return (_coef(ax, ay, az, m, m, m, gv, hx, hy, hz), _coef(ax, ay, fz, m, m, one, gv, hx, hy, hz),
            _coef(ax, fy, az, m, one, m, gv, hx, hy, hz), _coef(ax, fy, fz, m, one, one, gv, hx, hy, hz),
            _coef(fx, ay, az, one, m, m, gv, hx, hy, hz), _coef(fx, ay, fz, one, m, one, gv, hx, hy, hz),
            _coef(fx, fy, az, one, one, m, gv, hx, hy, hz), _coef(fx, fy, fz, one, one, one, gv, hx, hy, hz))


@njit(inline="always", cache=True)
def _upstream(g_val, g_grad, n, c, sx, sy, sz, zero, with_grad):
    """(value's upstream gradient, the gradient's upstream times d p / d x per axis) of point n, channel c."""
    if with_grad:
        return g_val[n, c], sx * g_grad[n, c, 0], sy * g_grad[n, c, 1], sz * g_grad[n, c, 2]
    return g_val[n, c], zero, zero, zero


@njit(parallel=True, cache=True)
def trilerp_forward(table, shape, u, with_grad):
    """-> (val (N, C), grad (N, C, 3)); grad is (N, C, 0)-shaped when not ``with_grad``."""
    n_pts, c_dim = u.shape[0], table.shape[1]
    tops, zero, one = _constants(shape, table)
    oy, ox = shape[2], shape[1] * shape[2]
    val = np.empty((n_pts, c_dim), table.dtype)
    grad = np.empty((n_pts, c_dim, 3 if with_grad else 0), table.dtype)
    for n in prange(n_pts):
        b, fx, fy, fz, sx, sy, sz = _cell(u, n, shape, tops, zero, one)
        for c in range(c_dim):
            c000, c001, c010, c011 = table[b, c], table[b + 1, c], table[b + oy, c], table[b + oy + 1, c]
            c100, c101 = table[b + ox, c], table[b + ox + 1, c]
            c110, c111 = table[b + ox + oy, c], table[b + ox + oy + 1, c]
            e00, e01, e10, e11 = c001 - c000, c011 - c010, c101 - c100, c111 - c110
            c00, c01, c10, c11 = c000 + fz * e00, c010 + fz * e01, c100 + fz * e10, c110 + fz * e11
            d0, d1 = c01 - c00, c11 - c10
            c0, c1 = c00 + fy * d0, c10 + fy * d1
            val[n, c] = c0 + fx * (c1 - c0)
            if with_grad:
                e0, e1 = e00 + fy * (e01 - e00), e10 + fy * (e11 - e10)
                grad[n, c, 0] = (c1 - c0) * sx
                grad[n, c, 1] = (d0 + fx * (d1 - d0)) * sy
                grad[n, c, 2] = (e0 + fx * (e1 - e0)) * sz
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
    tops, zero, one = _constants(shape, g_val)
    oy, ox = shape[2], shape[1] * shape[2]
    rows = np.empty(8 * n_pts, np.int64)
    vals = np.zeros((8 * n_pts, c_dim), g_val.dtype)
    n_rows = 0
    for n in range(n_pts):
        b, fx, fy, fz, sx, sy, sz = _cell(u, n, shape, tops, zero, one)
        r0, n_rows = compact_row(slot, rows, n_rows, b)
        r1, n_rows = compact_row(slot, rows, n_rows, b + 1)
        r2, n_rows = compact_row(slot, rows, n_rows, b + oy)
        r3, n_rows = compact_row(slot, rows, n_rows, b + oy + 1)
        r4, n_rows = compact_row(slot, rows, n_rows, b + ox)
        r5, n_rows = compact_row(slot, rows, n_rows, b + ox + 1)
        r6, n_rows = compact_row(slot, rows, n_rows, b + ox + oy)
        r7, n_rows = compact_row(slot, rows, n_rows, b + ox + oy + 1)
        for c in range(c_dim):
            gv, hx, hy, hz = _upstream(g_val, g_grad, n, c, sx, sy, sz, zero, with_grad)
            k0, k1, k2, k3, k4, k5, k6, k7 = _corner_coefs(fx, fy, fz, gv, hx, hy, hz, one)
            vals[r0, c] += k0
            vals[r1, c] += k1
            vals[r2, c] += k2
            vals[r3, c] += k3
            vals[r4, c] += k4
            vals[r5, c] += k5
            vals[r6, c] += k6
            vals[r7, c] += k7
    for r in range(n_rows):
        slot[rows[r]] = -1
    return rows[:n_rows], vals[:n_rows]


@njit(cache=True)
def _slab_bounds(rx, u, n_parts, tops, zero, one):
    """Split the table's ``rx`` x-slabs (rows ``i * Ry * Rz .. (i + 1) * Ry * Rz``) into ``n_parts``
    contiguous ranges holding about equal numbers of the points' corners -> bounds (n_parts + 1,)
    int64 in slabs: part t owns slabs ``bounds[t] <= i < bounds[t + 1]``."""
    counts = np.zeros(rx, np.int64)
    for n in range(u.shape[0]):
        i0, _, _ = _axis(u[n, 0], tops[0], zero, one)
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
    tops, zero, one = _constants(shape, g_val)
    oy, ox = shape[2], shape[1] * shape[2]
    bounds = _slab_bounds(shape[0], u, n_parts, tops, zero, one)
    for t in prange(n_parts):
        lo, hi = bounds[t], bounds[t + 1]
        for n in range(n_pts):
            i0, _, _ = _axis(u[n, 0], tops[0], zero, one)
            near, far = lo <= i0 < hi, lo <= i0 + 1 < hi          # corners dx = 0 / dx = 1 in this part
            if not (near or far):
                continue
            b, fx, fy, fz, sx, sy, sz = _cell(u, n, shape, tops, zero, one)
            for c in range(c_dim):
                gv, hx, hy, hz = _upstream(g_val, g_grad, n, c, sx, sy, sz, zero, with_grad)
                k0, k1, k2, k3, k4, k5, k6, k7 = _corner_coefs(fx, fy, fz, gv, hx, hy, hz, one)
                if near:
                    d_table[b, c] += k0
                    d_table[b + 1, c] += k1
                    d_table[b + oy, c] += k2
                    d_table[b + oy + 1, c] += k3
                if far:
                    d_table[b + ox, c] += k4
                    d_table[b + ox + 1, c] += k5
                    d_table[b + ox + oy, c] += k6
                    d_table[b + ox + oy + 1, c] += k7
