"""L-Tracing light visibility for surface points x light texels (backend dispatch, chunking)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.tracing.ltrace_numba import grid_values, march_numba
from ltcli.tracing.ltrace_torch import march_torch
from ltcli.tracing.pairs import make_pairs
from ltcli.tracing.params import ARRIVED, HIT_SELF, TIMEOUT_VISIBLE, LTraceParams

BACKENDS = ("auto", "numba", "torch")


@dataclass
class VisibilityResult:
    """vis (P, L) uint8 (1 = light visible), steps (P, L) uint16 (SDF evaluations, 0 where not
    traced), status (P, L) uint8 (``ltcli.tracing.params`` codes; 0 = back-facing)."""

    vis: np.ndarray
    steps: np.ndarray
    status: np.ndarray

    @property
    def rays(self) -> int:
        """Shadow rays traced (front-facing pairs)."""
        return int((self.status != 0).sum())


def visible_from_status(status: np.ndarray) -> np.ndarray:
    """uint8 visibility from status codes."""
    return np.isin(status, (ARRIVED, HIT_SELF, TIMEOUT_VISIBLE)).astype(np.uint8)


def choose_backend(sdf: SDF, backend: str) -> str:
    """'numba' for a CPU grid SDF, else 'torch' (neural fields, CUDA tensors)."""
    if backend not in BACKENDS:
        raise LtraceError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    is_cpu_grid = isinstance(sdf, GridSDF) and sdf.codes.device.type == "cpu"
    if backend == "numba" and not is_cpu_grid:
        raise LtraceError("the numba backend needs a grid SDF on the CPU (use sdf.to_grid() or --backend torch)")
    if backend == "auto":
        return "numba" if is_cpu_grid else "torch"
    return backend


def _sdf_at(sdf: SDF, points: np.ndarray) -> np.ndarray:
    """f at points (P,3) -> (P,) float32 on the CPU."""
    dev = sdf.codes.device if isinstance(sdf, GridSDF) else getattr(sdf, "device", torch.device("cpu"))
    with torch.no_grad():
        return sdf(torch.as_tensor(points, device=dev)).float().cpu().numpy()


def trace_visibility(sdf: SDF, points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, params: LTraceParams,
                     backend: str = "auto", chunk_rays: int = 1 << 22,
                     progress: Callable[[int], None] | None = None) -> VisibilityResult:
    """Visibility of L light directions from P surface points.

    points (P,3), unit normals (P,3), unit light directions (L,3) (toward the light), normalized
    world frame. Memory stays bounded: points are processed in chunks of ``chunk_rays // L``.
    ``progress(n)`` is called with the number of points finished after each chunk.
    """
    points = np.asarray(points, dtype=np.float32)
    normals = np.asarray(normals, dtype=np.float32)
    dirs = np.asarray(dirs, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or dirs.ndim != 2 \
            or dirs.shape[1] != 3:
        raise LtraceError("points/normals must be (P,3) and light directions (L,3)")
    for name, a in (("points", points), ("normals", normals), ("light directions", dirs)):
        if not np.isfinite(a).all():
            raise LtraceError(f"{name} hold NaN or inf")
    be = choose_backend(sdf, backend)
    cpu_grid = isinstance(sdf, GridSDF) and sdf.codes.device.type == "cpu"  # f(x) from the same lookup code
    n_pts, n_l = points.shape[0], dirs.shape[0]
    vis = np.zeros((n_pts, n_l), np.uint8)
    steps = np.zeros((n_pts, n_l), np.uint16)
    status = np.zeros((n_pts, n_l), np.uint8)
    step_pts = max(1, chunk_rays // max(n_l, 1))
    box = sdf.bound if isinstance(sdf, GridSDF) else None  # no surface outside a grid's box
    if be == "torch":
        dev = sdf.codes.device if isinstance(sdf, GridSDF) else getattr(sdf, "device", torch.device("cpu"))
        dirs_t = torch.as_tensor(dirs, device=dev)
    for s in range(0, n_pts, step_pts):
        sl = slice(s, min(s + step_pts, n_pts))
        if params.rule != "converge":
            fx = np.zeros(sl.stop - sl.start, np.float32)
        else:
            fx = grid_values(sdf, points[sl]) if cpu_grid else _sdf_at(sdf, points[sl])  # type: ignore[arg-type]
        if be == "numba":
            status[sl], steps[sl] = march_numba(sdf, points[sl], normals[sl], dirs, fx, params)  # type: ignore[arg-type]
        else:
            pairs = make_pairs(points[sl], normals[sl], dirs, params, fx, box)
            st, ns = march_torch(sdf, torch.as_tensor(points[sl], device=dev), dirs_t, pairs, params)
            status[sl][pairs.pi, pairs.li] = st
            steps[sl][pairs.pi, pairs.li] = ns
        if progress is not None:
            progress(sl.stop - sl.start)
    vis[:] = visible_from_status(status)
    return VisibilityResult(vis=vis, steps=steps, status=status)
