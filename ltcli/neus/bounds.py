"""Scene bounds for the grid field: the box of a visual hull carved from the training masks."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation

from ltcli.cameras import Camera


def visual_hull_mask(cameras: list[Camera], alphas: list[np.ndarray], pts: np.ndarray, *,
                     threshold: float = 0.05) -> np.ndarray:
    """(N,) bool: the points (N, 3) that every camera seeing them sees inside its mask
    (alpha > threshold). Masks that are all 1 carve nothing."""
    keep = np.ones(len(pts), bool)
    for cam, a in zip(cameras, alphas):
        idx = np.flatnonzero(keep)                  # points carved away need no further view
        uv, z = cam.project(pts[idx])
        with np.errstate(invalid="ignore"):
            col, row = np.floor(uv[:, 0]).astype(np.int64, copy=False), np.floor(uv[:, 1]).astype(np.int64, copy=False)
        seen = (z > 0) & np.isfinite(uv).all(1) & (col >= 0) & (row >= 0) & (col < cam.width) & (row < cam.height)
        inside = np.zeros(len(idx), bool)
        inside[seen] = a[row[seen], col[seen]] > threshold
        keep[idx] = inside | ~seen
    return keep


def visual_hull_aabb(cameras: list[Camera], alphas: list[np.ndarray], *, res: int = 64, radius: float = 1.0,
                     margin: float = 0.08, threshold: float = 0.05) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Axis-aligned box (min (3,), max (3,)) around the points of the cube [-radius, radius]^3
    (res^3 cell centres) inside the unit-radius ball and the visual hull
    (:func:`visual_hull_mask`), grown by ``margin`` (world units) and clipped to the cube. When
    nothing survives (inconsistent masks) the whole cube is returned."""
    t = (np.arange(res) + 0.5) / res * 2 * radius - radius
    pts = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    keep = (np.linalg.norm(pts, axis=1) <= radius) & visual_hull_mask(cameras, alphas, pts, threshold=threshold)
    full = ((-radius,) * 3, (radius,) * 3)
    if not keep.any():
        return full
    cell = 2 * radius / res
    lo = np.maximum(pts[keep].min(0) - cell / 2 - margin, -radius)
    hi = np.minimum(pts[keep].max(0) + cell / 2 + margin, radius)
    return tuple(float(v) for v in lo), tuple(float(v) for v in hi)


def hull_occupancy_prior(cameras: list[Camera], alphas: list[np.ndarray], aabb, res: int, *,
                         dilate: int = 1, threshold: float = 0.05) -> np.ndarray:
    """(res^3,) bool over the box ``aabb`` ((min, max) corners), flat index
    ``(ix * R + iy) * R + iz``: cells whose centre or a neighbour within ``dilate`` cells lies in
    the visual hull (dilated so that cells the surface only grazes are kept)."""
    lo, hi = np.asarray(aabb[0], np.float64), np.asarray(aabb[1], np.float64)
    t = (np.arange(res) + 0.5) / res
    g = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    m = visual_hull_mask(cameras, alphas, lo + g * (hi - lo), threshold=threshold).reshape(res, res, res)
    if dilate > 0:
        m = binary_dilation(m, structure=np.ones((3, 3, 3), bool), iterations=dilate)
    return m.reshape(-1)


def silhouette_distance(alpha: np.ndarray, level: float = 0.5) -> np.ndarray:
    """(H, W) signed distance in pixels from each pixel centre to the boundary of the silhouette
    ``alpha > level`` (< 0 inside): half a pixel less than the distance to the nearest pixel
    centre across it, and at antialiased pixels (alpha strictly between 0.02 and 0.98)
    ``level - alpha``, the offset of a straight edge whose box-filtered coverage is alpha
    (-inf everywhere for a silhouette that fills the image, +inf for an empty one)."""
    from scipy.ndimage import distance_transform_edt
    inside = alpha > level
    if inside.all() or not inside.any():
        return np.full(alpha.shape, -np.inf if inside.all() else np.inf)
    d = np.where(inside, 0.5 - distance_transform_edt(inside), distance_transform_edt(~inside) - 0.5)
    edge = (alpha > 0.02) & (alpha < 0.98)
    d[edge] = np.clip(level - alpha[edge], -0.5, 0.5)
    return d


def hull_signed_distance(cameras: list[Camera], alphas: list[np.ndarray], nodes: np.ndarray, res: int, *,
                         level: float = 0.5, smooth: float = 1.0, max_fill: float = 0.9) -> np.ndarray | None:
    """Signed distance (R^3,) float32 to the visual hull at the nodes (R^3, 3) of a regular
    grid over a box (flat index ``(ix * R + iy) * R + iz``, world units, < 0 inside).

    The hull is the intersection of the silhouette cones, so its signed distance is taken as the
    largest over the cameras that frame a node of the node's distance to that camera's cone:
    the pixel distance to the silhouette's boundary (:func:`silhouette_distance` of ``alpha >
    level``, interpolated bilinearly) times depth over focal length, i.e. measured across the
    ray. Inside the hull that is the distance to the nearest cone wall; outside, a lower bound
    of the distance to the hull, exact where one cone is nearest. The zero level lies on the
    silhouettes' edges to a fraction of a pixel and keeps the creases where cones meet; the
    distance transform of the carved nodes used before (until session 37) moved a cube's faces
    by 0.2-0.3 node spacings and its edges by about one (tests). A node no camera frames is
    uncarved: one node spacing inside. The result is then Gaussian-smoothed by ``smooth`` node
    spacings. None when the masks carve nothing useful: no node inside, more than ``max_fill``
    of the box inside (e.g. masks that are all 1), or an empty mask."""
    from scipy.ndimage import gaussian_filter, map_coordinates
    sdf = np.full(len(nodes), -np.inf)
    for cam, a in zip(cameras, alphas):
        d = silhouette_distance(np.asarray(a, np.float64), level)
        uv, z = cam.project(nodes)
        with np.errstate(invalid="ignore"):
            framed = ((z > 0) & np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0)
                      & (uv[:, 0] <= cam.width) & (uv[:, 1] <= cam.height))
        idx = np.flatnonzero(framed)
        if np.isinf(d).any():                       # a silhouette that is all or nothing
            px = np.full(len(idx), d.flat[0])
        else:
            px = map_coordinates(d, [uv[idx, 1] - 0.5, uv[idx, 0] - 0.5], order=1, mode="nearest")
        sdf[idx] = np.maximum(sdf[idx], px * z[idx] / (0.5 * (cam.fx + cam.fy)))
    spacing = float(np.mean((nodes.max(0) - nodes.min(0)) / (res - 1)))
    sdf = np.where(np.isneginf(sdf), -spacing, sdf)
    fill = float((sdf < 0).mean())
    if fill == 0.0 or fill > max_fill or not np.isfinite(sdf).all():
        return None
    if smooth > 0:
        sdf = gaussian_filter(sdf.reshape(res, res, res), smooth, mode="nearest").reshape(-1)
    return sdf.astype(np.float32)
