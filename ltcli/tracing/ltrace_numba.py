"""L-Tracing on a dense grid SDF: Numba ``parallel=True`` CPU kernel, 32 rays in flight per thread.

Each step's 8 trilinear loads depend on the previous step, so every thread keeps ``LANES``
independent rays in flight and refills a lane as soon as its ray finishes (FEASIBILITY-KERNELS.md:
5.6 -> 9.7 M rays/s). The lanes step in lockstep: one vector lookup for all of them
(``_lookup_lanes``: LLVM vector code with masked gathers, which Numba does not generate by
itself), then one vector update of every lane's march state and status (``_step_lanes``); only the
pair setup (refill) and the output writes are scalar. With the vector lookup, wider is faster:
CPU time per pass 8 -> 16 -> 32 lanes -13..-21 % -> -30 % (64: as 32); the vector decisions take
another 11-15 % off (blocks/glossy, load 2.4-4.8).
The scalar ``_lookup`` (camera rays, f at the points) compiles to straight-line code: no libm
``floorf`` calls (truncation of the non-negative grid coordinate instead) and unsigned flat indices
(no negative-index fix-ups). Grids above ``ltcli.sdf.grid.QUANTIZE_ABOVE``^3 samples are int16 codes:
the vector lookup reads each (x, x + 1) corner pair with one 32-bit gather. Arithmetic is float32
with float32 constants, in the order of ``ltcli.sdf.grid.trilinear`` and
``ltcli.tracing.ltrace_torch`` and without fused multiply-adds, so status and steps equal the torch
reference's bit for bit (all of blocks' first 512 k shadow rays; FMA contraction would be ~4 %
faster). CPU only: on CUDA the torch reference runs instead.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from ltcli.sdf.grid import GridSDF
from ltcli.tracing.params import LTraceParams

LANES = 32  # rays in flight per thread (the vector width of ``_lookup_lanes``)
BLOCK = 4096

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_U1 = np.uint64(1)


@njit(inline="always", cache=True)
def _lookup(gf, res, bound, scale, rm1, rm2, fs, px, py, pz):
    """Trilinear grid value at (px, py, pz), float32; see ``ltcli.sdf.grid`` for the formula.

    gf: the (R,R,R) [z,y,x] grid codes flattened (R^3,) float32 or int16; res: R as uint64; rm1, rm2: R-1,
    R-2 as float32; fs: the codes' scale (1 for float32).
    u >= 0, so the cell index int(min(u, R-2)) equals the reference's min(floor(u), R-2) (a float32 floor
    would be a libm call here); unsigned flat indices need no negative-index fix-ups."""
    cx = min(max(px, -bound), bound)
    cy = min(max(py, -bound), bound)
    cz = min(max(pz, -bound), bound)
    ux = min(max((cx + bound) * scale, _F0), rm1)
    uy = min(max((cy + bound) * scale, _F0), rm1)
    uz = min(max((cz + bound) * scale, _F0), rm1)
    ix = int(min(ux, rm2))
    iy = int(min(uy, rm2))
    iz = int(min(uz, rm2))
    wx = ux - np.float32(ix)
    wy = uy - np.float32(iy)
    wz = uz - np.float32(iz)
    b0 = np.uint64(ix) + res * (np.uint64(iy) + res * np.uint64(iz))
    b1 = b0 + res
    b2 = b0 + res * res
    b3 = b2 + res
    a = np.float32(gf[b0])
    c00 = a + (np.float32(gf[b0 + _U1]) - a) * wx
    a = np.float32(gf[b1])
    c01 = a + (np.float32(gf[b1 + _U1]) - a) * wx
    a = np.float32(gf[b2])
    c10 = a + (np.float32(gf[b2 + _U1]) - a) * wx
    a = np.float32(gf[b3])
    c11 = a + (np.float32(gf[b3 + _U1]) - a) * wx
    c0 = c00 + (c01 - c00) * wy
    c1 = c10 + (c11 - c10) * wy
    f = (c0 + (c1 - c0) * wz) * fs
    dx = px - cx
    dy = py - cy
    dz = pz - cz
    d2 = dx * dx + dy * dy + dz * dz
    if d2 > _F0:
        fc = max(f, _F0)
        f = np.float32(math.sqrt(d2 + fc * fc))
    return f


def _grid_args(grid: GridSDF) -> tuple:
    """The leading ``_lookup`` arguments of ``grid``: (gf, res, bound, scale, rm1, rm2, fs)."""
    gf = np.ascontiguousarray(grid.codes.detach().cpu().numpy()).reshape(-1)
    f32 = np.float32
    return (gf, np.uint64(grid.res), f32(grid.bound), f32((grid.res - 1) / (2.0 * grid.bound)), f32(grid.res - 1),
            f32(grid.res - 2), f32(grid.scale))


_VF = ir.VectorType(ir.FloatType(), LANES)
_VI = ir.VectorType(ir.IntType(64), LANES)
_VS = ir.VectorType(ir.IntType(32), LANES)


def _splat(builder: ir.IRBuilder, x: ir.Value, vt: ir.VectorType) -> ir.Value:
    v = builder.insert_element(ir.Constant(vt, ir.Undefined), x, ir.Constant(ir.IntType(32), 0))
    return builder.shuffle_vector(v, ir.Constant(vt, ir.Undefined),
                                  ir.Constant(ir.VectorType(ir.IntType(32), LANES), [0] * LANES))


def _call(builder: ir.IRBuilder, name: str, ret: ir.Type, args: list) -> ir.Value:
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, [a.type for a in args]), name)
    return builder.call(fn, args)


@intrinsic
def _lookup_lanes(typingctx, gf, res, bound, scale, rm1, rm2, fs, px, py, pz, wx, wy, wz, rr, out):
    """``_lookup`` of all LANES lanes at once, as LLVM vector code with masked gathers: out[j] = f(p[j] +
    rr[j] * w[j]) for the (LANES,) float32 arrays px..wz, rr, out. The same float32 operations as
    ``ltcli.sdf.grid.trilinear`` in the same order, without fused multiply-adds (so f equals the torch
    reference's bit for bit); min/max are compare-and-select (the operands are never NaN). int16 codes:
    one 32-bit gather per (x, x + 1) corner pair (4 gathers instead of 8), split into the two codes."""
    sig = types.void(gf, res, bound, scale, rm1, rm2, fs, px, py, pz, wx, wy, wz, rr, out)
    codes16 = gf.dtype == types.int16

    def codegen(context, builder, signature, args):
        def data(i: int) -> ir.Value:
            return context.make_array(signature.args[i])(context, builder, args[i]).data

        def vload(i: int) -> ir.Value:
            return builder.load(builder.bitcast(data(i), _VF.as_pointer()), align=4)

        def vmin(x, y):
            return builder.select(builder.fcmp_ordered("<", y, x), y, x)

        def vmax(x, y):
            return builder.select(builder.fcmp_ordered(">", y, x), y, x)

        def lerp(a, b, t):
            return builder.fadd(a, builder.fmul(builder.fsub(b, a), t))

        n = _splat(builder, args[1], _VI)
        b, sc, r1, r2, fsv = (_splat(builder, args[i], _VF) for i in (2, 3, 4, 5, 6))
        zero = ir.Constant(_VF, [0.0] * LANES)
        r = vload(13)
        p = [builder.fadd(vload(7 + a), builder.fmul(r, vload(10 + a))) for a in range(3)]
        c = [vmin(vmax(pa, builder.fneg(b)), b) for pa in p]
        u = [vmin(vmax(builder.fmul(builder.fadd(ca, b), sc), zero), r1) for ca in c]
        i = [builder.fptosi(vmin(ua, r2), _VI) for ua in u]
        w = [builder.fsub(ua, builder.sitofp(ia, _VF)) for ua, ia in zip(u, i)]
        b0 = builder.add(i[0], builder.mul(n, builder.add(i[1], builder.mul(n, i[2]))))
        b2 = builder.add(b0, builder.mul(n, n))
        base = _splat(builder, builder.ptrtoint(data(0), ir.IntType(64)), _VI)
        mask = ir.Constant(ir.VectorType(ir.IntType(1), LANES), [1] * LANES)

        def gather(idx, vt, size):
            addr = builder.inttoptr(builder.add(base, builder.mul(idx, ir.Constant(_VI, [size] * LANES))),
                                    ir.VectorType(vt.element.as_pointer(), LANES))
            name = f"llvm.masked.gather.v{LANES}{'f' if vt is _VF else 'i'}32.v{LANES}p0"
            return _call(builder, name, vt, [addr, ir.Constant(ir.IntType(32), size), mask, ir.Constant(vt, ir.Undefined)])

        def row_x(k):  # the corners k, k + 1 interpolated in x
            if codes16:  # little endian: code k in the low half, code k + 1 in the high half
                v, s16 = gather(k, _VS, 2), ir.Constant(_VS, [16] * LANES)
                return lerp(builder.sitofp(builder.ashr(builder.shl(v, s16), s16), _VF),
                            builder.sitofp(builder.ashr(v, s16), _VF), w[0])
            return lerp(gather(k, _VF, 4), gather(builder.add(k, ir.Constant(_VI, [1] * LANES)), _VF, 4), w[0])

        row = [row_x(k) for k in (b0, builder.add(b0, n), b2, builder.add(b2, n))]
        f = lerp(lerp(row[0], row[1], w[1]), lerp(row[2], row[3], w[1]), w[2])
        if codes16:  # float32 grids: fs = 1, x 1 is exact
            f = builder.fmul(f, fsv)
        d = [builder.fsub(pa, ca) for pa, ca in zip(p, c)]
        d2 = builder.fadd(builder.fadd(builder.fmul(d[0], d[0]), builder.fmul(d[1], d[1])), builder.fmul(d[2], d[2]))
        fc = vmax(f, zero)
        outside = _call(builder, f"llvm.sqrt.v{LANES}f32", _VF, [builder.fadd(d2, builder.fmul(fc, fc))])
        f = builder.select(builder.fcmp_ordered(">", d2, zero), outside, f)
        builder.store(f, builder.bitcast(data(14), _VF.as_pointer()), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _step_lanes(typingctx, fo, rr, wr, fp, sp, fl, rl, cs, sl, hm, ns, bud, stv, converge, eps, offset, lip, radius,
                omd, tail):
    """One step of every lane's march decision, as LLVM vector code (the masked rules of
    ``ltcli.tracing.ltrace_torch``, same float32 operations in the same order): from f = fo (LANES,), update
    the lane state rr (r), wr, fp, sp, fl, rl, hm (float32) and ns, bud (int32) in place and write each
    lane's status code (0: still marching) to stv (int32)."""
    sig = types.void(fo, rr, wr, fp, sp, fl, rl, cs, sl, hm, ns, bud, stv, converge, eps, offset, lip, radius,
                     omd, tail)

    def codegen(context, builder, signature, args):
        def ptr(i: int, vt: ir.VectorType) -> ir.Value:
            arr = context.make_array(signature.args[i])(context, builder, args[i])
            return builder.bitcast(arr.data, vt.as_pointer())

        ld = {i: builder.load(ptr(i, _VS if i in (10, 11) else _VF), align=4) for i in range(12)}
        fo_, r, w, fpv, spv, flv, rlv, csv, slv, hmv, nsv, budv = (ld[i] for i in range(12))
        cv = args[13] if args[13].type == ir.IntType(1) else builder.trunc(args[13], ir.IntType(1))
        conv = _splat(builder, cv, ir.VectorType(ir.IntType(1), LANES))
        eps_, off, lip_, rad, omd_ = (_splat(builder, args[i], _VF) for i in (14, 15, 16, 17, 18))
        tl = builder.trunc(args[19], ir.IntType(32))
        tail_pos = builder.icmp_signed(">", tl, ir.Constant(ir.IntType(32), 0))
        tailf = _splat(builder, builder.sitofp(tl, ir.FloatType()), _VF)
        tail1 = _splat(builder, builder.add(tl, ir.Constant(ir.IntType(32), 1)), _VS)
        tail_ok = _splat(builder, tail_pos, ir.VectorType(ir.IntType(1), LANES))
        one_f, zero_f = ir.Constant(_VF, [1.0] * LANES), ir.Constant(_VF, [0.0] * LANES)
        si = lambda v: ir.Constant(_VS, [v] * LANES)  # noqa: E731
        fc = builder.fcmp_ordered
        band, bor, bnot, sel = builder.and_, builder.or_, builder.not_, builder.select

        f = builder.fdiv(fo_, lip_)
        nsv = builder.add(nsv, si(1))
        fail = band(fc(">", w, one_f), fc("<", builder.fadd(f, fpv), spv))
        valid = bnot(fail)
        hit = band(valid, band(conv, fc("<", f, eps_)))
        own = bor(fc("<=", r, rad), fc(">=", f, builder.fsub(builder.fmul(builder.fmul(omd_, r), csv), slv)))
        arrive = band(valid, band(bnot(hit), fc("<=", builder.fsub(r, f), off)))
        st = sel(hit, sel(own, si(2), si(3)), sel(arrive, si(1), si(0)))
        wf = builder.fmul(w, f)
        step = sel(valid, sel(fc(">", hmv, wf), hmv, wf), builder.fmul(spv, builder.fsub(one_f, w)))
        st0 = builder.icmp_signed("==", st, si(0))
        t4 = band(valid, band(st0, band(fc(">", hmv, zero_f), fc("<=", builder.fsub(r, step), off))))
        st = sel(t4, si(4), st)
        flv = sel(valid, f, flv)
        rlv = sel(valid, r, rlv)
        rnew = builder.fsub(r, step)
        w = sel(fail, one_f, w)
        out = band(builder.icmp_signed("==", st, si(0)), builder.icmp_signed(">=", nsv, budv))
        ok = bor(fc("<=", rlv, rad), fc(">=", flv, builder.fsub(builder.fmul(builder.fmul(omd_, rlv), csv), slv)))
        enter = band(band(out, conv), band(bnot(ok), band(tail_ok, fc("==", hmv, zero_f))))
        st = sel(band(band(out, conv), ok), si(4), st)
        st = sel(band(out, bnot(bor(band(conv, ok), enter))), si(5), st)
        hmv = sel(enter, builder.fdiv(rnew, tailf), hmv)
        budv = sel(enter, builder.add(budv, tail1), budv)
        for i, v in ((1, rnew), (2, w), (3, f), (4, step), (5, flv), (6, rlv), (9, hmv)):
            builder.store(v, ptr(i, _VF), align=4)
        for i, v in ((10, nsv), (11, budv), (12, st)):
            builder.store(v, ptr(i, _VS), align=4)
        return context.get_dummy_value()

    return sig, codegen


@njit(inline="always", cache=True)
def _setup(pts, nrm, dirs, fx, p, q, start, r2, box, adaptive, iters, cap, radius):
    """Per-ray setup of pair (p, q), as ``ltcli.tracing.pairs.make_pairs`` (float64, same order).

    Returns (cos, r0, slack, budget); cos <= 0 means back-facing (not traced)."""
    c = (np.float64(nrm[p, 0]) * np.float64(dirs[q, 0]) + np.float64(nrm[p, 1]) * np.float64(dirs[q, 1])
         + np.float64(nrm[p, 2]) * np.float64(dirs[q, 2]))
    if c <= 0.0:
        return c, _F0, _F0, 0
    if start > 0.0:
        t0 = start
    else:
        x0, x1, x2 = np.float64(pts[p, 0]), np.float64(pts[p, 1]), np.float64(pts[p, 2])
        b = x0 * np.float64(dirs[q, 0]) + x1 * np.float64(dirs[q, 1]) + x2 * np.float64(dirs[q, 2])
        cc = x0 * x0 + x1 * x1 + x2 * x2 - r2
        disc = max(b * b - cc, 0.0)
        t0 = -b + math.sqrt(disc)
        for a in range(3):  # or where the ray leaves the grid's box, if earlier
            wa = np.float64(dirs[q, a])
            xa = np.float64(pts[p, a])
            if wa > 0.0:
                t0 = min(t0, (box - xa) / wa)
            elif wa < 0.0:
                t0 = min(t0, (-box - xa) / wa)
        t0 = max(t0, 0.0)
    budget = iters
    if adaptive > 0.0:
        s = min(c, 1.0)
        ratio = math.log(max(adaptive, 1e-300) / max(t0, 1e-300))
        if ratio >= 0.0:
            nb = 0.0
        elif s >= 1.0:
            nb = 1.0
        else:
            nb = math.ceil(ratio / math.log1p(-s))
        nb = min(nb + 1.0, np.float64(cap))
        budget = max(iters, int(nb))
    slack = min(max(-fx[p], _F0), radius)
    return c, np.float32(t0), slack, budget


@njit(parallel=True, cache=True)
def _march_kernel(gf, res, bound, scale, rm1, rm2, fs, pts, nrm, dirs, fx, start, r2, box, adaptive, iters, cap,
                  converge, eps, offset, lip, relax, radius, omd, tail, status, steps):
    n_p, n_l = status.shape
    pts_per_block = max(1, BLOCK // n_l)
    nblk = (n_p + pts_per_block - 1) // pts_per_block
    for b in prange(nblk):
        k1 = min((b + 1) * pts_per_block, n_p) * n_l
        nxt = b * pts_per_block * n_l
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
        cs = np.zeros(LANES, np.float32)
        sl = np.zeros(LANES, np.float32)
        bud = np.zeros(LANES, np.int32)
        ns = np.zeros(LANES, np.int32)
        hm = np.zeros(LANES, np.float32)  # tail check: minimum step (0: not in the tail)
        fo = np.zeros(LANES, np.float32)
        stv = np.zeros(LANES, np.int32)
        while True:
            busy = False
            for j in range(LANES):
                if act[j] and stv[j] != 0:  # the lane's ray finished in the last step
                    k = lk[j]
                    status[k // n_l, k % n_l] = stv[j]
                    steps[k // n_l, k % n_l] = ns[j]
                    act[j] = False
                while not act[j] and nxt < k1:  # (re)fill an idle lane with the next front-facing pair
                    k = nxt
                    nxt += 1
                    p, q = k // n_l, k % n_l
                    c, t0, slk, bg = _setup(pts, nrm, dirs, fx, p, q, start, r2, box, adaptive, iters, cap, radius)
                    if c > 0.0:
                        lk[j] = k
                        act[j] = True
                        px0[j], py0[j], pz0[j] = pts[p, 0], pts[p, 1], pts[p, 2]
                        wx[j], wy[j], wz[j] = dirs[q, 0], dirs[q, 1], dirs[q, 2]
                        rr[j] = t0
                        rl[j] = t0
                        cs[j] = np.float32(c)
                        sl[j] = slk
                        bud[j] = bg
                        wr[j] = relax
                        fp[j] = _F0
                        sp[j] = _F0
                        fl[j] = _F0
                        ns[j] = 0
                        hm[j] = _F0
                busy = busy or act[j]
            if not busy:
                break
            _lookup_lanes(gf, res, bound, scale, rm1, rm2, fs, px0, py0, pz0, wx, wy, wz, rr, fo)  # idle lanes: ignored
            _step_lanes(fo, rr, wr, fp, sp, fl, rl, cs, sl, hm, ns, bud, stv, converge, eps, offset, lip, radius, omd,
                        tail)


def march_numba(grid: GridSDF, points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, fx: np.ndarray,
                params: LTraceParams) -> tuple[np.ndarray, np.ndarray]:
    """Trace every front-facing (point, light) pair through ``grid`` (CPU): points (P,3), unit
    normals (P,3), light directions (L,3), fx (P,) the SDF at the points. The pair setup
    (front-facing test, start distance, budget, slack) is done in the kernel, exactly as
    ``ltcli.tracing.pairs.make_pairs``. Returns status (P, L) uint8 and steps (P, L) uint16.
    """
    n_p, n_l = points.shape[0], dirs.shape[0]
    status = np.zeros((n_p, n_l), dtype=np.uint8)
    steps = np.zeros((n_p, n_l), dtype=np.uint16)
    if n_p == 0 or n_l == 0:
        return status, steps
    f32 = np.float32
    c32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    _march_kernel(*_grid_args(grid), c32(points), c32(normals), c32(dirs), c32(fx), float(params.start or 0.0),
                  float(params.sphere_radius) ** 2, grid.bound, float(params.adaptive or 0.0), int(params.iters),
                  int(params.adaptive_cap), params.rule == "converge", f32(params.eps), f32(params.offset),
                  f32(params.lipschitz), f32(params.relax), f32(params.radius), f32(1.0 - params.delta),
                  int(params.tail), status, steps)
    return status, steps


@njit(parallel=True, cache=True)
def _camera_kernel(gf, res, bound, scale, rm1, rm2, fs, o, d, t0, t1, iters, eps, lip, hit, t_out):
    for i in prange(o.shape[0]):
        t = t0[i]
        if not t1[i] > 0.0:
            continue
        for _ in range(iters):
            f = _lookup(gf, res, bound, scale, rm1, rm2, fs, o[i, 0] + t * d[i, 0], o[i, 1] + t * d[i, 1],
                        o[i, 2] + t * d[i, 2])
            if lip != _F1:
                f = f / lip
            if f < eps:
                hit[i] = True
                break
            t += f
            if t > t1[i]:
                break
        t_out[i] = t


def sphere_trace_numba(grid: GridSDF, origins: np.ndarray, dirs: np.ndarray, t0: np.ndarray, t1: np.ndarray,
                       iters: int, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-ray sphere tracing through ``grid`` (CPU) from t0 to t1 (N,) float32 (t1 NaN or
    <= 0: a miss): t <- t + f / L until f < eps. Returns hit (N,) bool and t (N,) float32."""
    n = origins.shape[0]
    hit = np.zeros(n, np.bool_)
    t_out = np.ascontiguousarray(np.nan_to_num(t0, nan=0.0), dtype=np.float32).copy()
    f32 = np.float32
    _camera_kernel(*_grid_args(grid), np.ascontiguousarray(origins, dtype=np.float32),
                   np.ascontiguousarray(dirs, dtype=np.float32), t_out.copy(),
                   np.ascontiguousarray(np.nan_to_num(t1, nan=-1.0), dtype=np.float32), int(iters),
                   f32(eps), f32(grid.lipschitz), hit, t_out)
    return hit, t_out


@njit(parallel=True, cache=True)
def _lookup_kernel(gf, res, bound, scale, rm1, rm2, fs, pts, out):
    for i in prange(pts.shape[0]):
        out[i] = _lookup(gf, res, bound, scale, rm1, rm2, fs, pts[i, 0], pts[i, 1], pts[i, 2])


def grid_values(grid: GridSDF, points: np.ndarray) -> np.ndarray:
    """The grid SDF at points (P,3) -> (P,) float32 (CPU; same formula as ``GridSDF.__call__``)."""
    out = np.zeros(points.shape[0], np.float32)
    _lookup_kernel(*_grid_args(grid), np.ascontiguousarray(points, dtype=np.float32), out)
    return out
