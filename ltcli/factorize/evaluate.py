"""Factor quality numbers that need no image: light correlation and light support."""

from __future__ import annotations

import torch

from ltcli.factorize.samples import SurfaceSamples
from ltcli.lights import LightGrid
from ltcli.reflectance.shading import grid_tensors


def light_support(samples: SurfaceSamples, grid: LightGrid, chunk: int = 65536) -> torch.Tensor:
    """(L,) bool: texels that light at least one sample (front-lit and V > 0 somewhere) -- the
    only texels the images constrain."""
    dirs, _ = grid_tensors(grid)
    seen = torch.zeros(grid.n, dtype=torch.bool)
    for s in range(0, len(samples), chunk):
        n = samples.normals[s:s + chunk]
        seen |= (((n @ dirs.T) > 0) & (samples.vis[s:s + chunk] > 0)).any(0)
    return seen


def light_correlation(pred: torch.Tensor, true: torch.Tensor, support: torch.Tensor | None = None) -> float:
    """Mean over RGB of the Pearson correlation of predicted and true light (L, 3) over the
    supported texels (scale-invariant per channel, as the albedo/light scale is ambiguous)."""
    p, t = pred.double(), true.double()
    if support is not None:
        p, t = p[support], t[support]
    p = p - p.mean(0)
    t = t - t.mean(0)
    corr = (p * t).sum(0) / (p.norm(dim=0) * t.norm(dim=0)).clamp_min(1e-12)
    return float(corr.mean())
