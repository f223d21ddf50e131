"""Surface samples: the per-pixel data factorization trains on.

One sample per foreground pixel whose camera ray hits the surface (world frame = normalized
scene frame, +Z up): ``points`` (P, 3), unit ``normals`` (P, 3), unit ``view_dirs`` (P, 3) from
the point toward the camera, observed ``rgb`` (P, 3) linear radiance, light visibility ``vis``
(P, L) uint8 (0..255 = V in [0, 1], row-major lat-long texels of the light grid), and where
each sample came from: ``view`` (P,) int64 index into ``view_names`` and ``pixel`` (P,) int64
row-major pixel index in that view (for writing images back).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class SurfaceSamples:
    points: torch.Tensor
    normals: torch.Tensor
    view_dirs: torch.Tensor
    rgb: torch.Tensor
    vis: torch.Tensor
    view: torch.Tensor
    pixel: torch.Tensor
    view_names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        p = self.points.shape[0]
        for name in ("normals", "view_dirs", "rgb"):
            if getattr(self, name).shape != (p, 3):
                raise ValueError(f"{name} must be ({p}, 3), got {tuple(getattr(self, name).shape)}")
        if self.vis.ndim != 2 or self.vis.shape[0] != p or self.vis.dtype != torch.uint8:
            raise ValueError(f"vis must be uint8 ({p}, L), got {self.vis.dtype} {tuple(self.vis.shape)}")
        if self.view.shape != (p,) or self.pixel.shape != (p,):
            raise ValueError("view and pixel must be (P,)")

    def __len__(self) -> int:
        return self.points.shape[0]

    def subset(self, idx: torch.Tensor) -> "SurfaceSamples":
        return SurfaceSamples(self.points[idx], self.normals[idx], self.view_dirs[idx], self.rgb[idx],
                              self.vis[idx], self.view[idx], self.pixel[idx], self.view_names)

    def visibility(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """V in [0, 1] as float32 (P or |idx|, L)."""
        v = self.vis if idx is None else self.vis[idx]
        return v.float() / 255.0

    @staticmethod
    def quantize_vis(vis: torch.Tensor) -> torch.Tensor:
        """V in [0, 1] (any float dtype) -> uint8 0..255 (round to nearest)."""
        return torch.round(vis.float().clamp(0.0, 1.0) * 255.0).to(torch.uint8)
