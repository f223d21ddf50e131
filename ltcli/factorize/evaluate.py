"""Factor quality numbers that need no image (light correlation and light support) and the
ground truth they are scored against (light on the grid, per-view albedo)."""

from __future__ import annotations

import numpy as np
import torch

from ltcli.dataset import Dataset
from ltcli.datasets.load import block_mean
from ltcli.factorize.inputs import ViewMaps
from ltcli.factorize.samples import SurfaceSamples
from ltcli.io import exr, probes
from ltcli.lights import LightGrid
from ltcli.reflectance.shading import grid_tensors


def ground_truth_albedo(m: ViewMaps) -> np.ndarray | None:
    """A view's ground-truth albedo (h, w, 3) linear RGB at its maps' resolution (block-averaged
    from the image's; a grey one repeated over RGB), or None without one."""
    gt = m.view.gt("albedo")
    if gt is None:
        return None
    gt = gt if gt.shape[:2] == m.mask.shape else block_mean(gt, m.factor)
    return np.repeat(gt, 3, -1) if gt.shape[-1] == 1 else gt[..., :3]


def ground_truth_light(ds: Dataset, grid: LightGrid) -> torch.Tensor | None:
    """The dataset's ground-truth light on ``grid`` (L, 3) float32 linear (resampled by solid-angle
    area average when stored at another size), or None without one."""
    path = ds.gt_light_path
    if path is None:
        return None
    img = exr.read_rgb_exr(path)[..., :3]
    if img.shape[:2] != (grid.h, grid.w):
        img = probes.resample_probe(img, grid.h, grid.w)
    return torch.as_tensor(np.asarray(img, np.float32).reshape(-1, 3))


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
