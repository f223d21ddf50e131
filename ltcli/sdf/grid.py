"""A signed distance field sampled on a dense corner-aligned grid, with trilinear lookup.

Layout: ``values[iz, iy, ix]`` (R, R, R) float32, sample (ix, iy, iz) at world point
``-bound + (ix, iy, iz) * voxel`` with ``voxel = 2 * bound / (R - 1)`` (``align_corners=True``).

Outside the box the lookup clamps to the border sample c and returns
``sqrt(|p - c|^2 + max(f(c), 0)^2)``: for a surface inside the box this is still a lower bound
of the true distance (c is the projection of p onto the convex box, so every surface point y
satisfies |p - y|^2 >= |p - c|^2 + |c - y|^2), so sphere tracing from outside the grid is safe.
The Numba kernel (``ltcli.tracing.ltrace_numba``) implements exactly this formula.

Grids above ``QUANTIZE_ABOVE``^3 samples (the 192^3 and 256^3 GT grids of thin scenes) are stored
as int16 codes with one scale, s = max|v| / 32767 (error <= s / 2, 1.1e-5 on thin's grid): the
field is then trilinear(codes) * s, interpolated on the integer-valued float32 corners and scaled
at the end, by the torch lookup and the Numba kernel alike. Half the bytes per lookup: on thin's
256^3 grid ``ltrace bench visibility --scene thin --scene blocks`` went 0.66x / 0.90x / 0.85x ->
0.84x / 1.31x / 1.10x Embree (three runs against the float32 parent, load 1.2-2.9); 128^3 grids
(8 MB float32) stay float32, where the lookup is not memory-bound.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.base import SDF


QUANTIZE_ABOVE = 128  # grids with a larger R are stored as int16 codes and one scale


def trilinear(values: torch.Tensor, bound: float, x: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Trilinear lookup of ``values`` (R,R,R) [z,y,x] (float32, or int16 codes of the field / ``scale``)
    at points x (N,3) -> (N,), float32: the corners interpolated in float32, then times ``scale``.

    Differentiable in x (autograd gives the piecewise-trilinear gradient).
    """
    res = values.shape[0]
    xf = x.to(torch.float32)
    per_unit = (res - 1) / (2.0 * bound)
    c = xf.clamp(-bound, bound)
    u = (c + bound) * per_unit
    u = u.clamp(0.0, res - 1.0)
    i0 = u.detach().floor().clamp(max=res - 2).long()
    w = u - i0.to(u.dtype)
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    flat = values.reshape(-1)
    r2 = res * res
    base = (i0[:, 2] * res + i0[:, 1]) * res + i0[:, 0]

    def at(dz: int, dy: int, dx: int) -> torch.Tensor:
        return flat[base + (dz * r2 + dy * res + dx)].to(torch.float32)

    def lerp(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return a + (b - a) * t

    c00 = lerp(at(0, 0, 0), at(0, 0, 1), wx)
    c01 = lerp(at(0, 1, 0), at(0, 1, 1), wx)
    c10 = lerp(at(1, 0, 0), at(1, 0, 1), wx)
    c11 = lerp(at(1, 1, 0), at(1, 1, 1), wx)
    f = lerp(lerp(c00, c01, wy), lerp(c10, c11, wy), wz) * np.float32(scale)
    d2 = ((xf - c) ** 2).sum(-1)
    outside = d2 > 0
    if bool(outside.any()):
        f = torch.where(outside, torch.sqrt(d2 + f.clamp(min=0.0) ** 2), f)
    return f


class GridSDF(SDF):
    """A dense grid SDF over [-bound, bound]^3: ``values`` (R,R,R) float32 [z,y,x], the field at the samples.

    The lookup reads ``codes``: ``values`` itself, or for R > ``QUANTIZE_ABOVE`` int16 codes with
    ``values = codes * scale``. ``values`` given as an int16 tensor are codes (with their ``scale``)."""

    def __init__(self, values: torch.Tensor | np.ndarray, bound: float = 1.0, lipschitz: float = 1.0,
                 scale: float = 1.0):
        v = torch.as_tensor(values)
        if v.dtype != torch.int16:
            v = v.to(torch.float32)
        if v.ndim != 3 or len(set(v.shape)) != 1 or v.shape[0] < 2:
            raise LtraceError(f"grid SDF must be a cube of at least 2^3 samples, got shape {tuple(v.shape)}")
        if v.dtype == torch.float32 and not bool(torch.isfinite(v).all()):
            raise LtraceError("grid SDF holds NaN or inf values")
        if bound <= 0:
            raise LtraceError(f"grid bound must be positive, got {bound}")
        if v.dtype == torch.float32 and v.shape[0] > QUANTIZE_ABOVE:
            a = v.detach().cpu().numpy().astype(np.float64)
            scale = float(np.float32(max(float(np.abs(a).max()), 1e-30) / 32767.0))
            v = torch.from_numpy(np.clip(np.round(a / scale), -32767, 32767).astype(np.int16)).to(v.device)
        self.codes = v.contiguous()
        self.scale = float(np.float32(scale)) if v.dtype == torch.int16 else 1.0
        self.bound = float(bound)
        self.lipschitz = float(lipschitz)

    @property
    def values(self) -> torch.Tensor:
        """(R,R,R) float32, the field at the samples: ``codes`` itself, or int16 codes times
        ``scale`` (made on each access; lookups read ``codes``)."""
        if self.codes.dtype == torch.float32:
            return self.codes
        return self.codes.to(torch.float32) * np.float32(self.scale)

    @property
    def res(self) -> int:
        return int(self.codes.shape[0])

    @property
    def voxel(self) -> float:
        """Sample spacing in world units."""
        return 2.0 * self.bound / (self.res - 1)

    def to(self, device: torch.device | str) -> "GridSDF":
        return GridSDF(self.codes.to(device), self.bound, self.lipschitz, self.scale)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return trilinear(self.codes, self.bound, x, self.scale).to(x.dtype)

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

    @staticmethod
    def load(folder: Path) -> "GridSDF":
        """The grid an ``extract-mesh`` artifact folder holds: ``sdf_grid.npy`` (R^3 float32,
        [z, y, x]) and ``sdf_grid.json`` (its ``bound`` and the field's ``lipschitz``), on the CPU."""
        npy, meta = Path(folder) / "sdf_grid.npy", Path(folder) / "sdf_grid.json"
        for f in (npy, meta):
            if not f.is_file():
                raise LtraceError(f"{folder}: missing {f.name}")
        info = json.loads(meta.read_text())
        return GridSDF(np.load(npy), bound=float(info["bound"]), lipschitz=float(info.get("lipschitz", 1.0)))
