"""Camera-ray surface finding on an SDF: sphere tracing, then a secant/bisection refinement.

Rays start where they enter the bounding sphere (radius ``sphere_radius``, normalized frame) and
march t <- t + f/L until f < ``eps`` (a hit) or they leave the sphere (a miss). A hit is refined
on a sign-change bracket [t, t + s] (s grown from ``eps`` by 4x until f < 0, up to 4 tries):
``refine`` regula-falsi steps, each replaced by a bisection when it would not shrink the bracket
by half. Without a bracket (a grazing touch) the sphere-traced point is kept. Normals are the
normalized SDF gradient. Works for any SDF on its device (the march runs in the Numba kernel for
a CPU grid SDF, in torch otherwise); chunked to bound memory.
"""

from __future__ import annotations

import numpy as np
import torch

from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.tracing.ltrace_numba import sphere_trace_numba


def ray_sphere(origins: torch.Tensor, dirs: torch.Tensor, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry/exit distances (N,) of rays (unit dirs) through the sphere |p| = radius; NaN on a miss."""
    b = (origins * dirs).sum(-1)
    c = (origins * origins).sum(-1) - radius * radius
    disc = b * b - c
    sq = torch.sqrt(disc.clamp(min=0))
    bad = disc < 0
    t0 = torch.where(bad, torch.full_like(b, float("nan")), (-b - sq).clamp(min=0))
    t1 = torch.where(bad, torch.full_like(b, float("nan")), -b + sq)
    return t0, t1


def _march(sdf: SDF, o: torch.Tensor, d: torch.Tensor, sphere_radius: float, iters: int,
           eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Sphere tracing from the bounding sphere: hit (N,) bool, t (N,) (Numba for a CPU grid)."""
    t0, t1 = ray_sphere(o, d, sphere_radius)
    if isinstance(sdf, GridSDF) and sdf.codes.device.type == "cpu":
        hit, t = sphere_trace_numba(sdf, o.numpy(), d.numpy(), t0.numpy(), t1.numpy(), iters, eps)
        return torch.as_tensor(hit), torch.as_tensor(t)
    lip = float(sdf.lipschitz)
    t = torch.nan_to_num(t0, nan=0.0)
    alive = ~torch.isnan(t0) & (t1 > 0)
    hit = torch.zeros_like(alive)
    act = alive.nonzero()[:, 0]
    for _ in range(iters):
        if act.numel() == 0:
            break
        f = sdf(o[act] + t[act, None] * d[act]) / lip
        h = f < eps
        hit[act[h]] = True
        t[act[~h]] += f[~h]
        act = act[~h]
        act = act[t[act] <= t1[act]]
    return hit, t


def _trace_chunk(sdf: SDF, o: torch.Tensor, d: torch.Tensor, sphere_radius: float, iters: int, eps: float,
                 refine: int) -> tuple[torch.Tensor, torch.Tensor]:
    hit, t = _march(sdf, o, d, sphere_radius, iters, eps)
    # refine hits on a sign-change bracket
    idx = hit.nonzero()[:, 0]
    if idx.numel() and refine > 0:
        lo = t[idx].clone()
        f_lo = sdf(o[idx] + lo[:, None] * d[idx])
        hi = lo.clone()
        f_hi = f_lo.clone()
        found = f_lo <= 0
        s = eps
        for _ in range(4):
            cand = lo + s
            fc = sdf(o[idx] + cand[:, None] * d[idx])
            new = ~found & (fc <= 0)
            hi = torch.where(new, cand, hi)
            f_hi = torch.where(new, fc, f_hi)
            found = found | new
            s *= 4.0
        br = found & (f_lo > 0)
        for k in range(refine):
            width = hi - lo
            sec = lo + f_lo * width / (f_lo - f_hi).clamp(min=1e-30)
            mid = lo + 0.5 * width
            use_mid = (k % 2 == 1) | ~torch.isfinite(sec) | (sec <= lo) | (sec >= hi)
            tm = torch.where(use_mid, mid, sec)
            fm = sdf(o[idx] + tm[:, None] * d[idx])
            pos = fm > 0
            lo = torch.where(br & pos, tm, lo)
            f_lo = torch.where(br & pos, fm, f_lo)
            hi = torch.where(br & ~pos, tm, hi)
            f_hi = torch.where(br & ~pos, fm, f_hi)
        denom = (f_lo - f_hi).clamp(min=1e-30)
        t_ref = torch.where(br, lo + f_lo * (hi - lo) / denom, t[idx])
        t[idx] = torch.where(torch.isfinite(t_ref), t_ref, t[idx])
    return hit, t


def trace_surface(sdf: SDF, origins: np.ndarray, dirs: np.ndarray, sphere_radius: float = 1.0, iters: int = 256,
                  eps: float = 1e-4, refine: int = 8, chunk: int = 1 << 18,
                  device: torch.device | str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """First surface hits of rays origins (N,3) + t dirs (N,3) (unit), normalized frame.

    Returns hit (N,) bool, t (N,) float32 (inf on a miss), points (N,3) float32 and unit normals
    (N,3) float32 (zeros on a miss).
    """
    dev = torch.device(device) if device is not None else getattr(sdf, "device", None)
    if dev is None:
        vals = getattr(sdf, "values", None)
        dev = vals.device if vals is not None else torch.device("cpu")
    n = origins.shape[0]
    hit = np.zeros(n, bool)
    t = np.full(n, np.inf, np.float32)
    pts = np.zeros((n, 3), np.float32)
    nrm = np.zeros((n, 3), np.float32)
    with torch.no_grad():
        for s in range(0, n, chunk):
            o = torch.as_tensor(origins[s : s + chunk], dtype=torch.float32, device=dev)
            d = torch.as_tensor(dirs[s : s + chunk], dtype=torch.float32, device=dev)
            h, tt = _trace_chunk(sdf, o, d, sphere_radius, iters, eps, refine)
            p = o + tt[:, None] * d
            hn = h.cpu().numpy()
            hit[s : s + chunk] = hn
            t[s : s + chunk] = np.where(hn, tt.cpu().numpy(), np.inf)
            pts[s : s + chunk] = np.where(hn[:, None], p.cpu().numpy(), 0.0)
            if bool(h.any()):
                nn = sdf.normal(p[h]).float().cpu().numpy()
                block = nrm[s : s + chunk]
                block[hn] = nn
    return hit, t, pts, nrm
