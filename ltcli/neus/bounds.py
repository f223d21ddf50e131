"""Scene bounds for the grid field: the box of a visual hull carved from the training masks."""

from __future__ import annotations

import numpy as np

from ltcli.cameras import Camera


def visual_hull_aabb(cameras: list[Camera], alphas: list[np.ndarray], *, res: int = 64, radius: float = 1.0,
                     margin: float = 0.08, threshold: float = 0.05) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Axis-aligned box (min (3,), max (3,)) around the points of the cube [-radius, radius]^3
    (res^3 cell centres) that every camera seeing them sees inside its mask (alpha > threshold),
    grown by ``margin`` (world units) and clipped to the cube. Masks that are all 1 carve nothing;
    when nothing survives (inconsistent masks) the whole cube is returned."""
    t = (np.arange(res) + 0.5) / res * 2 * radius - radius
    pts = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    keep = np.linalg.norm(pts, axis=1) <= radius
    for cam, a in zip(cameras, alphas):
        uv, z = cam.project(pts)
        with np.errstate(invalid="ignore"):
            col, row = np.floor(uv[:, 0]).astype(np.int64, copy=False), np.floor(uv[:, 1]).astype(np.int64, copy=False)
        seen = (z > 0) & np.isfinite(uv).all(1) & (col >= 0) & (row >= 0) & (col < cam.width) & (row < cam.height)
        inside = np.zeros(len(pts), bool)
        inside[seen] = a[row[seen], col[seen]] > threshold
        keep &= inside | ~seen
    full = ((-radius,) * 3, (radius,) * 3)
    if not keep.any():
        return full
    cell = 2 * radius / res
    lo = np.maximum(pts[keep].min(0) - cell / 2 - margin, -radius)
    hi = np.minimum(pts[keep].max(0) + cell / 2 + margin, radius)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)
