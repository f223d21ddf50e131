"""Surface samples from a dataset artifact and a visibility artifact (per-view maps).

Visibility payload read here (the layout the tracing stage writes; docs/contracts.md):
``views/<view>/geometry.exr`` with channels P.x P.y P.z (hit point, normalized world frame),
N.x N.y N.z (unit normal) and ``hit`` (1 where the pixel's ray hits the surface), and
``views/<view>/vis.exr`` with half channels ``vis.000`` .. ``vis.{L-1}`` (V in [0, 1] per light
texel, row-major lat-long) and header attrs ``ltrace.light_h`` / ``ltrace.light_w``. The maps
may be coarser than the dataset images by an integer factor; the images are then block-averaged
to match. A sample is a pixel with hit = 1 and dataset alpha > 0.5. Its colour is
un-composited from the dataset background, rgb = (image - (1 - alpha) background) / alpha, the
surface's own radiance at pixels the silhouette only partly covers (at 64 x 64 these edge
pixels cost a Lambert re-render ~3 dB when taken as they are; measured on builtin blocks).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ltcli.dataset import Dataset, View
from ltcli.datasets.load import block_mean
from ltcli.errors import LtraceError
from ltcli.factorize.samples import SurfaceSamples
from ltcli.io import exr
from ltcli.lights import LightGrid


@dataclass
class ViewMaps:
    """One view's maps at the visibility resolution: rgb (h, w, 3), alpha (h, w), mask (h, w) bool
    (hit and alpha > 0.5), and the downscale factor from the dataset image."""

    view: View
    rgb: np.ndarray
    alpha: np.ndarray
    mask: np.ndarray
    factor: int


def visibility_views(vis_dir: Path) -> list[str]:
    """Names of the views a visibility artifact has maps for (sorted)."""
    root = vis_dir / "views"
    if not root.is_dir():
        raise LtraceError(f"{vis_dir} has no per-view visibility maps (views/<view>/vis.exr); "
                          "run `ltrace visibility` with per-view output")
    return sorted(p.name for p in root.iterdir() if (p / "vis.exr").is_file() and (p / "geometry.exr").is_file())


def light_grid_of(vis_dir: Path, view: str) -> LightGrid:
    """The light grid a view's vis.exr was traced for (its ltrace.light_h / light_w attrs)."""
    _, attrs = exr.read_exr(vis_dir / "views" / view / "vis.exr")
    try:
        return LightGrid(int(attrs["ltrace.light_h"]), int(attrs["ltrace.light_w"]))
    except KeyError:
        raise LtraceError(f"{vis_dir}/views/{view}/vis.exr lacks ltrace.light_h / ltrace.light_w attributes") from None


def load_view(dataset: Dataset, vis_dir: Path, name: str, grid: LightGrid, index: int
              ) -> tuple[SurfaceSamples, ViewMaps]:
    """Samples of one view (``index`` = its position in the sample set's view list)."""
    view = dataset.view(name)
    geo, _ = exr.read_exr(vis_dir / "views" / name / "geometry.exr")
    vis_ch, attrs = exr.read_exr(vis_dir / "views" / name / "vis.exr")
    need = ["P.x", "P.y", "P.z", "N.x", "N.y", "N.z", "hit"]
    missing = [c for c in need if c not in geo]
    if missing:
        raise LtraceError(f"{vis_dir}/views/{name}/geometry.exr lacks channels {missing}")
    names = exr.texel_channel_names(grid.n)
    if any(c not in vis_ch for c in names) or (int(attrs.get("ltrace.light_h", -1)), int(attrs.get("ltrace.light_w", -1))) != (grid.h, grid.w):
        raise LtraceError(f"{vis_dir}/views/{name}/vis.exr is not a {grid.h}x{grid.w} visibility map")
    h, w = geo["hit"].shape
    rgba = view.rgba()
    factor = rgba.shape[0] // h
    if factor < 1 or rgba.shape[0] != h * factor or rgba.shape[1] != w * factor:
        raise LtraceError(f"view {name}: visibility maps {w}x{h} do not divide the image "
                          f"{rgba.shape[1]}x{rgba.shape[0]} by an integer factor")
    rgba = block_mean(rgba, factor)
    mask = (geo["hit"] > 0.5) & (rgba[..., 3] > 0.5)
    idx = np.flatnonzero(mask)
    p = np.stack([geo[c].reshape(-1)[idx] for c in ("P.x", "P.y", "P.z")], -1)
    n = np.stack([geo[c].reshape(-1)[idx] for c in ("N.x", "N.y", "N.z")], -1)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    eye = view.camera.c2w[:3, 3]
    wo = eye[None] - p
    wo = wo / np.maximum(np.linalg.norm(wo, axis=-1, keepdims=True), 1e-12)
    vis = np.stack([vis_ch[c].reshape(-1)[idx] for c in names], -1)
    alpha = rgba[..., 3].reshape(-1)[idx, None]
    bg = np.asarray(dataset.background, np.float32)[None]
    rgb = np.clip((rgba[..., :3].reshape(-1, 3)[idx] - (1.0 - alpha) * bg) / alpha, 0.0, None)
    samples = SurfaceSamples(
        torch.as_tensor(p, dtype=torch.float32), torch.as_tensor(n, dtype=torch.float32),
        torch.as_tensor(wo, dtype=torch.float32), torch.as_tensor(rgb, dtype=torch.float32),
        SurfaceSamples.quantize_vis(torch.as_tensor(vis)), torch.full((len(idx),), index, dtype=torch.int64),
        torch.as_tensor(idx, dtype=torch.int64), [name])
    return samples, ViewMaps(view, rgba[..., :3], rgba[..., 3], mask, factor)


def concat(parts: list[SurfaceSamples], names: list[str]) -> SurfaceSamples:
    """One sample set from per-view sets (their ``view`` indices already global into ``names``)."""
    cat = {k: torch.cat([getattr(s, k) for s in parts]) for k in
           ("points", "normals", "view_dirs", "rgb", "vis", "view", "pixel")}
    return SurfaceSamples(**cat, view_names=list(names))
