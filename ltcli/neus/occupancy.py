"""Occupancy grid for empty-space skipping (instant-NGP / NeuS2 style, for an SDF).

A boolean grid (R^3 cells) over the field's box ``aabb`` (normalized frame). A cell is occupied
when it may hold samples with non-zero NeuS opacity: inside the visual-hull ``prior`` (cells
seen outside some training mask are empty for good) and, once training has shaped the surface,
``|f(centre)| <= lipschitz * half_diagonal + band / s`` (the logistic density of sharpness s is
below ~2 % of its peak farther than 4 / s from the surface). The marching renderer evaluates
the field only at samples in occupied cells.
"""

from __future__ import annotations

import torch
from torch import nn

from ltcli.fields.base import SurfaceField


class OccupancyGrid(nn.Module):
    """``occ`` and ``prior``: (R^3,) bool buffers, flat index ``(ix * R + iy) * R + iz``, over
    the box ``aabb`` (2, 3) (min, max corners)."""

    def __init__(self, aabb: torch.Tensor, res: int, prior: torch.Tensor | None = None) -> None:
        super().__init__()
        self.res = int(res)
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        p = torch.ones(self.res ** 3, dtype=torch.bool) if prior is None else prior.reshape(-1).to(torch.bool).clone()
        if p.numel() != self.res ** 3:
            raise ValueError(f"occupancy prior has {p.numel()} cells, expected {self.res ** 3}")
        self.register_buffer("prior", p)
        self.register_buffer("occ", p.clone())

    def centers(self) -> torch.Tensor:
        """Cell centres (R^3, 3), world frame, in flat-index order."""
        lo, hi = self.aabb[0], self.aabb[1]
        t = (torch.arange(self.res, device=lo.device, dtype=torch.float32) + 0.5) / self.res
        g = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
        return lo + g * (hi - lo)

    def lookup(self, x: torch.Tensor) -> torch.Tensor:
        """Points (..., 3) -> (...) bool: inside the box and in an occupied cell."""
        lo, hi = self.aabb[0], self.aabb[1]
        u = (x - lo) / (hi - lo)
        inside = ((u >= 0) & (u < 1)).all(-1)
        i = (u.clamp(0, 1 - 1e-6) * self.res).long()
        flat = (i[..., 0] * self.res + i[..., 1]) * self.res + i[..., 2]
        return inside & self.occ[flat]

    @torch.no_grad()
    def update(self, field: SurfaceField, inv_s: float, *, band: float = 4.0, lipschitz: float = 1.5,
               chunk: int = 1 << 16) -> float:
        """Re-mark the cells from the field's SDF at their centres; returns the occupied fraction."""
        x = self.centers()
        sdf = torch.cat([field.sdf(x[i:i + chunk]) for i in range(0, x.shape[0], chunk)])
        half_diag = 0.5 * float(((self.aabb[1] - self.aabb[0]) / self.res).norm())
        self.occ.copy_(self.prior & (sdf.abs() <= lipschitz * half_diag + band / max(inv_s, 1e-6)))
        return float(self.occ.float().mean())
