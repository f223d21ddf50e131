"""L-Tracing reference implementation in plain torch (any SDF, CPU or CUDA).

Marches the rays of ``RayPairs`` exactly as documented in ``ltcli.tracing.params``; finished
rays are retired every step (the state of the active rays is compacted). The Numba kernel
(``ltcli.tracing.ltrace_numba``) performs the same float32 operations in the same order (no fused
multiply-adds), so on a grid SDF the two give the same status and steps bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch

from ltcli.sdf.base import SDF
from ltcli.tracing.pairs import RayPairs
from ltcli.tracing.params import (ARRIVED, HIT_OTHER, HIT_SELF, TIMEOUT_OCCLUDED, TIMEOUT_VISIBLE,
                                  LTraceParams)


def march_torch(sdf: SDF, points: torch.Tensor, dirs: torch.Tensor, pairs: RayPairs,
                params: LTraceParams) -> tuple[np.ndarray, np.ndarray]:
    """March the M rays; points (P,3) and dirs (L,3) float32 on the SDF's device.

    Returns status (M,) uint8 (``params`` status codes) and steps (M,) uint16 (SDF evaluations).
    """
    dev = points.device
    m = pairs.m
    status = torch.zeros(m, dtype=torch.uint8, device=dev)
    steps = torch.zeros(m, dtype=torch.int32, device=dev)
    if m == 0:
        return status.cpu().numpy(), steps.cpu().numpy().astype(np.uint16)
    idx = torch.arange(m, device=dev)
    pi = torch.as_tensor(pairs.pi, device=dev)
    li = torch.as_tensor(pairs.li, device=dev)
    x0 = points[pi]
    wd = dirs[li]
    r = torch.as_tensor(pairs.r0, device=dev).clone()
    cos = torch.as_tensor(pairs.cos, device=dev)
    slack = torch.as_tensor(pairs.slack, device=dev)
    budget = torch.as_tensor(pairs.budget, device=dev)
    wr = torch.full((m,), float(np.float32(params.relax)), dtype=torch.float32, device=dev)
    f_prev = torch.zeros_like(r)
    step_prev = torch.zeros_like(r)
    f_last = torch.zeros_like(r)
    r_last = r.clone()
    ns = torch.zeros(m, dtype=torch.int32, device=dev)
    hm = torch.zeros_like(r)  # tail check: minimum step (0: not in the tail)
    tail = int(params.tail)
    converge = params.rule == "converge"
    eps, offset = float(np.float32(params.eps)), float(np.float32(params.offset))
    radius, omd = float(np.float32(params.radius)), float(np.float32(1.0 - params.delta))
    lip = float(np.float32(params.lipschitz))
    with torch.no_grad():
        while idx.numel() > 0:
            f = sdf(x0 + r[:, None] * wd).to(torch.float32)
            if lip != 1.0:
                f = f / lip
            ns += 1
            fail = (wr > 1.0) & (f + f_prev < step_prev)
            valid = ~fail
            hit = valid & (f < eps) if converge else torch.zeros_like(valid)
            arrive = valid & ~hit & ((r - f) <= offset)
            st = torch.zeros(idx.shape, dtype=torch.uint8, device=dev)
            own = (r <= radius) | (f >= (omd * r) * cos - slack)
            st[hit & own] = HIT_SELF
            st[hit & ~own] = HIT_OTHER
            st[arrive] = ARRIVED
            # validated points step w * f; failed ones step back (Keinert et al. 2014)
            step = torch.where(valid, torch.maximum(wr * f, hm), step_prev * (1.0 - wr))
            st[valid & (st == 0) & (hm > 0) & ((r - step) <= offset)] = TIMEOUT_VISIBLE
            f_last = torch.where(valid, f, f_last)
            r_last = torch.where(valid, r, r_last)
            r = r - step
            wr = torch.where(fail, torch.ones_like(wr), wr)
            f_prev, step_prev = f, step
            out = (st == 0) & (ns >= budget)
            if converge:
                ok = (r_last <= radius) | (f_last >= (omd * r_last) * cos - slack)
                st[out & ok] = TIMEOUT_VISIBLE
                enter = out & ~ok & (hm == 0) if tail > 0 else torch.zeros_like(out)
                hm = torch.where(enter, r / np.float32(tail), hm)
                budget = torch.where(enter, budget + (tail + 1), budget)
                st[out & ~ok & ~enter] = TIMEOUT_OCCLUDED
            else:
                st[out] = TIMEOUT_OCCLUDED
            fin = st != 0
            if bool(fin.any()):
                status[idx[fin]] = st[fin]
                steps[idx[fin]] = ns[fin]
                keep = ~fin
                idx, x0, wd, r, cos, budget, wr = idx[keep], x0[keep], wd[keep], r[keep], cos[keep], budget[keep], wr[keep]
                slack, hm = slack[keep], hm[keep]
                f_prev, step_prev, f_last, r_last, ns = f_prev[keep], step_prev[keep], f_last[keep], r_last[keep], ns[keep]
    return status.cpu().numpy(), steps.cpu().numpy().astype(np.uint16)
