"""L-Tracing on a dense grid SDF: Numba ``parallel=True`` CPU kernel, 8 rays in flight per thread.

The hot loop is memory-latency bound (each step's 8 trilinear loads depend on the previous
step), so every thread interleaves ``LANES`` independent rays and refills a lane as soon as its
ray finishes (FEASIBILITY-KERNELS.md: 5.6 -> 9.7 M rays/s on this CPU). Arithmetic is float32
with float32 constants, in the order of ``ltcli.sdf.grid.trilinear`` and
``ltcli.tracing.ltrace_torch`` (decisions match the torch reference up to rounding ties).
CPU only: on CUDA the torch reference runs instead.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ltcli.sdf.grid import GridSDF
from ltcli.tracing.pairs import RayPairs
from ltcli.tracing.params import LTraceParams

LANES = 8
BLOCK = 4096

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)


@njit(inline="always", cache=True)
def _lookup(g, bound, scale, rm1, px, py, pz):
    """Trilinear grid value at (px, py, pz), float32; see ``ltcli.sdf.grid`` for the formula."""
    res = g.shape[0]
    cx = min(max(px, -bound), bound)
    cy = min(max(py, -bound), bound)
    cz = min(max(pz, -bound), bound)
    ux = min(max((cx + bound) * scale, _F0), rm1)
    uy = min(max((cy + bound) * scale, _F0), rm1)
    uz = min(max((cz + bound) * scale, _F0), rm1)
    ix = min(int(math.floor(ux)), res - 2)
    iy = min(int(math.floor(uy)), res - 2)
    iz = min(int(math.floor(uz)), res - 2)
    wx = ux - np.float32(ix)
    wy = uy - np.float32(iy)
    wz = uz - np.float32(iz)
    a = g[iz, iy, ix]
    c00 = a + (g[iz, iy, ix + 1] - a) * wx
    a = g[iz, iy + 1, ix]
    c01 = a + (g[iz, iy + 1, ix + 1] - a) * wx
    a = g[iz + 1, iy, ix]
    c10 = a + (g[iz + 1, iy, ix + 1] - a) * wx
    a = g[iz + 1, iy + 1, ix]
    c11 = a + (g[iz + 1, iy + 1, ix + 1] - a) * wx
    c0 = c00 + (c01 - c00) * wy
    c1 = c10 + (c11 - c10) * wy
    f = c0 + (c1 - c0) * wz
    dx = px - cx
    dy = py - cy
    dz = pz - cz
    d2 = dx * dx + dy * dy + dz * dz
    if d2 > _F0:
        fc = max(f, _F0)
        f = np.float32(math.sqrt(d2 + fc * fc))
    return f


@njit(parallel=True, cache=True)
def _march_kernel(g, bound, scale, rm1, pts, dirs, pi, li, r0, cos, budget, slack, converge, eps, offset, lip,
                  relax, radius, omd, status, steps):
    m = pi.shape[0]
    nblk = (m + BLOCK - 1) // BLOCK
    for b in prange(nblk):
        k1 = min((b + 1) * BLOCK, m)
        nxt = b * BLOCK
        lk = np.zeros(LANES, np.int64)
        act = np.zeros(LANES, np.bool_)
        px0 = np.zeros(LANES, np.float32)
        py0 = np.zeros(LANES, np.float32)
        pz0 = np.zeros(LANES, np.float32)
        wx = np.zeros(LANES, np.float32)
        wy = np.zeros(LANES, np.float32)
        wz = np.zeros(LANES, np.float32)
        rr = np.zeros(LANES, np.float32)
        wr = np.zeros(LANES, np.float32)
        fp = np.zeros(LANES, np.float32)
        sp = np.zeros(LANES, np.float32)
        fl = np.zeros(LANES, np.float32)
        rl = np.zeros(LANES, np.float32)
        ns = np.zeros(LANES, np.int32)
        nact = 0
        for j in range(LANES):
            if nxt < k1:
                k = nxt
                nxt += 1
                lk[j] = k
                act[j] = True
                nact += 1
                p, q = pi[k], li[k]
                px0[j], py0[j], pz0[j] = pts[p, 0], pts[p, 1], pts[p, 2]
                wx[j], wy[j], wz[j] = dirs[q, 0], dirs[q, 1], dirs[q, 2]
                rr[j] = r0[k]
                rl[j] = r0[k]
                wr[j] = relax
                fp[j] = _F0
                sp[j] = _F0
                fl[j] = _F0
                ns[j] = 0
        while nact > 0:
            for j in range(LANES):
                if not act[j]:
                    continue
                k = lk[j]
                r = rr[j]
                f = _lookup(g, bound, scale, rm1, px0[j] + r * wx[j], py0[j] + r * wy[j], pz0[j] + r * wz[j])
                if lip != _F1:
                    f = f / lip
                ns[j] += 1
                w = wr[j]
                st = 0
                if w > _F1 and f + fp[j] < sp[j]:
                    step = sp[j] * (_F1 - w)
                    wr[j] = _F1
                else:
                    if converge and f < eps:
                        st = 2 if (r <= radius or f >= (omd * r) * cos[k] - slack[k]) else 3
                    elif r - f <= offset:
                        st = 1
                    step = w * f
                    fl[j] = f
                    rl[j] = r
                rr[j] = r - step
                fp[j] = f
                sp[j] = step
                if st == 0 and ns[j] >= budget[k]:
                    if converge and fl[j] >= (omd * rl[j]) * cos[k] - slack[k]:
                        st = 4
                    else:
                        st = 5
                if st != 0:
                    status[k] = st
                    steps[k] = ns[j]
                    if nxt < k1:
                        k = nxt
                        nxt += 1
                        lk[j] = k
                        p, q = pi[k], li[k]
                        px0[j], py0[j], pz0[j] = pts[p, 0], pts[p, 1], pts[p, 2]
                        wx[j], wy[j], wz[j] = dirs[q, 0], dirs[q, 1], dirs[q, 2]
                        rr[j] = r0[k]
                        rl[j] = r0[k]
                        wr[j] = relax
                        fp[j] = _F0
                        sp[j] = _F0
                        fl[j] = _F0
                        ns[j] = 0
                    else:
                        act[j] = False
                        nact -= 1


def march_numba(grid: GridSDF, points: np.ndarray, dirs: np.ndarray, pairs: RayPairs,
                params: LTraceParams) -> tuple[np.ndarray, np.ndarray]:
    """March the M rays of ``pairs`` through ``grid`` (CPU); points (P,3), dirs (L,3).

    Returns status (M,) uint8 and steps (M,) uint16, as ``ltrace_torch.march_torch``.
    """
    g = np.ascontiguousarray(grid.values.detach().cpu().numpy(), dtype=np.float32)
    status = np.zeros(pairs.m, dtype=np.uint8)
    steps = np.zeros(pairs.m, dtype=np.uint16)
    if pairs.m == 0:
        return status, steps
    f32 = np.float32
    _march_kernel(g, f32(grid.bound), f32((grid.res - 1) / (2.0 * grid.bound)), f32(grid.res - 1),
                  np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(dirs, dtype=np.float32),
                  pairs.pi, pairs.li, pairs.r0, pairs.cos, pairs.budget, pairs.slack, params.rule == "converge",
                  f32(params.eps), f32(params.offset), f32(params.lipschitz), f32(params.relax),
                  f32(params.radius), f32(1.0 - params.delta), status, steps)
    return status, steps
