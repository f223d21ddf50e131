"""A signed distance field sampled on a dense corner-aligned grid, with trilinear lookup.

Layout: ``values[iz, iy, ix]`` (R, R, R) float32, sample (ix, iy, iz) at world point
``-bound + (ix, iy, iz) * voxel`` with ``voxel = 2 * bound / (R - 1)`` (``align_corners=True``).

Outside the box the lookup clamps to the border sample c and returns
``sqrt(|p - c|^2 + max(f(c), 0)^2)``: for a surface inside the box this is still a lower bound
of the true distance (c is the projection of p onto the convex box, so every surface point y
satisfies |p - y|^2 >= |p - c|^2 + |c - y|^2), so sphere tracing from outside the grid is safe.
The Numba kernel (``ltcli.tracing.ltrace_numba``) implements exactly this formula.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.base import SDF


def trilinear(values: torch.Tensor, bound: float, x: torch.Tensor) -> torch.Tensor:
    """Trilinear lookup of ``values`` (R,R,R) [z,y,x] at points x (N,3) -> (N,), float32.

    Differentiable in x (autograd gives the piecewise-trilinear gradient).
    """
    res = values.shape[0]
    xf = x.to(values.dtype)
    scale = (res - 1) / (2.0 * bound)
    c = xf.clamp(-bound, bound)
    u = (c + bound) * scale
    u = u.clamp(0.0, res - 1.0)
    i0 = u.detach().floor().clamp(max=res - 2).long()
    w = u - i0.to(u.dtype)
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    flat = values.reshape(-1)
    r2 = res * res
    base = (i0[:, 2] * res + i0[:, 1]) * res + i0[:, 0]

    def at(dz: int, dy: int, dx: int) -> torch.Tensor:
        return flat[base + (dz * r2 + dy * res + dx)]

    def lerp(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return a + (b - a) * t

    c00 = lerp(at(0, 0, 0), at(0, 0, 1), wx)
    c01 = lerp(at(0, 1, 0), at(0, 1, 1), wx)
    c10 = lerp(at(1, 0, 0), at(1, 0, 1), wx)
    c11 = lerp(at(1, 1, 0), at(1, 1, 1), wx)
    f = lerp(lerp(c00, c01, wy), lerp(c10, c11, wy), wz)
    d2 = ((xf - c) ** 2).sum(-1)
    outside = d2 > 0
    if bool(outside.any()):
        f = torch.where(outside, torch.sqrt(d2 + f.clamp(min=0.0) ** 2), f)
    return f


class GridSDF(SDF):
    """A dense grid SDF: ``values`` (R,R,R) float32 [z,y,x] over [-bound, bound]^3."""

    def __init__(self, values: torch.Tensor | np.ndarray, bound: float = 1.0, lipschitz: float = 1.0):
        v = torch.as_tensor(values, dtype=torch.float32)
        if v.ndim != 3 or len(set(v.shape)) != 1 or v.shape[0] < 2:
            raise LtraceError(f"grid SDF must be a cube of at least 2^3 samples, got shape {tuple(v.shape)}")
        if not bool(torch.isfinite(v).all()):
            raise LtraceError("grid SDF holds NaN or inf values")
        if bound <= 0:
            raise LtraceError(f"grid bound must be positive, got {bound}")
        self.values = v.contiguous()
        self.bound = float(bound)
        self.lipschitz = float(lipschitz)

    @property
    def res(self) -> int:
        return int(self.values.shape[0])

    @property
    def voxel(self) -> float:
        """Sample spacing in world units."""
        return 2.0 * self.bound / (self.res - 1)

    def to(self, device: torch.device | str) -> "GridSDF":
        return GridSDF(self.values.to(device), self.bound, self.lipschitz)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return trilinear(self.values, self.bound, x).to(x.dtype)

    def to_grid(self, res: int = 128, bound: float = 1.0) -> "GridSDF":
        if res == self.res and bound == self.bound:
            return self
        return GridSDF.from_function(self, res=res, bound=bound)

    @staticmethod
    def grid_points(res: int, bound: float) -> torch.Tensor:
        """World coordinates of the samples, (R^3, 3) float64, in [z,y,x] storage order."""
        lin = torch.linspace(-bound, bound, res, dtype=torch.float64)
        z, y, x = torch.meshgrid(lin, lin, lin, indexing="ij")
        return torch.stack([x, y, z], dim=-1).reshape(-1, 3)

    @staticmethod
    def from_function(
        fn: SDF | Callable[[torch.Tensor], torch.Tensor], res: int = 128, bound: float = 1.0, chunk: int = 1 << 20
    ) -> "GridSDF":
        """Sample ``fn`` (points (N,3) float64 -> (N,)) at the grid corners, in chunks."""
        if res < 2:
            raise LtraceError(f"grid resolution must be >= 2, got {res}")
        pts = GridSDF.grid_points(res, bound)
        out = torch.empty(pts.shape[0], dtype=torch.float32)
        with torch.no_grad():
            for s in range(0, pts.shape[0], chunk):
                out[s : s + chunk] = fn(pts[s : s + chunk]).to(torch.float32)
        lip = float(getattr(fn, "lipschitz", 1.0))
        return GridSDF(out.reshape(res, res, res), bound=bound, lipschitz=lip)
