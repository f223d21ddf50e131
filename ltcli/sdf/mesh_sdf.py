"""Signed distance of a watertight triangle mesh, baked into a ``GridSDF``.

- Near the surface (every grid sample within ``band`` voxels of a triangle) the value is the
  exact Euclidean distance to the closest triangle (closest point on each triangle, Ericson,
  *Real-Time Collision Detection* 5.1.5), found by visiting each triangle's expanded bounding
  box (Numba).
- Farther out, the value is a certified lower bound within sqrt(3) voxels of the truth:
  max(w, D + w - sqrt(3) h), w the band width, h the voxel, D the Euclidean distance transform to
  the band (a grid point at distance d > w from the surface has a band sample within
  d - w + sqrt(3) h), so sphere tracing stays safe.
- Sign: inside any closed component (ray-parity test through trimesh/Embree) near the surface;
  elsewhere, the band splits space into regions, and the regions not connected to the grid
  border are inside.

Overlapping closed parts are fine: outside every part the distance to all triangles is the
distance to the union (buried triangles are never nearest).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage
import torch
import trimesh
from numba import njit

from ltcli.errors import LtraceError
from ltcli.sdf.grid import GridSDF


#: half-extent of the grid a normalized ground-truth mesh is baked into: the mesh touches the unit
#: sphere, the grid holds it with a margin (the visibility and relight stages share it)
GT_GRID_BOUND = 1.1


@njit(cache=True)
def _point_triangle_dist2(px, py, pz, a, b, c):
    """Squared distance from point p to triangle (a, b, c) (each (3,) float64)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz
    bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        qx, qy, qz = a[0] + v * abx - px, a[1] + v * aby - py, a[2] + v * abz - pz
        return qx * qx + qy * qy + qz * qz
    cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cpx * cpx + cpy * cpy + cpz * cpz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        qx, qy, qz = a[0] + w * acx - px, a[1] + w * acy - py, a[2] + w * acz - pz
        return qx * qx + qy * qy + qz * qz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        qx = b[0] + w * (c[0] - b[0]) - px
        qy = b[1] + w * (c[1] - b[1]) - py
        qz = b[2] + w * (c[2] - b[2]) - pz
        return qx * qx + qy * qy + qz * qz
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    qx = a[0] + abx * v + acx * w - px
    qy = a[1] + aby * v + acy * w - py
    qz = a[2] + abz * v + acz * w - pz
    return qx * qx + qy * qy + qz * qz


@njit(cache=True)
def _rasterize_band(tris, res, bound, reach, dist2):
    """Min squared distance of every sample within ``reach`` of a triangle's box; dist2 [z,y,x]."""
    h = 2.0 * bound / (res - 1)
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        for k in range(3):
            mn = min(a[k], b[k], c[k]) - reach
            mx = max(a[k], b[k], c[k]) + reach
            lo[k] = max(0, int(math.ceil((mn + bound) / h)))
            hi[k] = min(res - 1, int(math.floor((mx + bound) / h)))
        for iz in range(lo[2], hi[2] + 1):
            pz = -bound + iz * h
            for iy in range(lo[1], hi[1] + 1):
                py = -bound + iy * h
                for ix in range(lo[0], hi[0] + 1):
                    px = -bound + ix * h
                    d = _point_triangle_dist2(px, py, pz, a, b, c)
                    if d < dist2[iz, iy, ix]:
                        dist2[iz, iy, ix] = d


def mesh_to_grid(mesh: trimesh.Trimesh, res: int = 128, bound: float = 1.0, band: int = 3) -> GridSDF:
    """Bake the signed distance of a closed mesh (normalized frame) into a res^3 grid."""
    if len(mesh.faces) == 0:
        raise LtraceError("mesh has no faces")
    comps = mesh.split(only_watertight=False)
    if not mesh.is_watertight or not all(c.is_watertight for c in comps):
        raise LtraceError("the mesh is not watertight (its signed distance is undefined); repair it or "
                          "use --method mesh")
    if np.abs(mesh.vertices).max() >= bound:
        raise LtraceError(f"mesh extends beyond the grid box [-{bound}, {bound}]^3")
    h = 2.0 * bound / (res - 1)
    w = band * h
    dist2 = np.full((res, res, res), np.inf)
    tris = np.ascontiguousarray(mesh.vertices[mesh.faces], dtype=np.float64)
    _rasterize_band(tris, res, bound, w, dist2)
    near = dist2 <= w * w
    dist = np.sqrt(np.where(near, dist2, 0.0))
    edt = scipy.ndimage.distance_transform_edt(~near, sampling=h)
    far = np.maximum(w, edt + w - math.sqrt(3.0) * h)
    dist = np.where(near, dist, far)
    # sign: regions outside the band not connected to the border are inside
    labels, _ = scipy.ndimage.label(~near)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    inside = ~near & ~np.isin(labels, border[border > 0]) & (labels > 0)
    zi, yi, xi = np.nonzero(near)
    pts = np.stack([xi, yi, zi], axis=1) * h - bound
    inside_near = np.zeros(len(pts), bool)
    for c in comps:
        inside_near |= c.contains(pts)
    inside[zi, yi, xi] = inside_near
    sdf = np.where(inside, -dist, dist).astype(np.float32)
    return GridSDF(sdf, bound=bound)


#: resolutions ``fit_mesh_grid`` tries, in order (8, 28 and 64 MB of float32)
FIT_RESOLUTIONS = (128, 192, 256)


def fitted_bound(mesh: trimesh.Trimesh, res: int, margin_voxels: float = 3.0) -> float:
    """Half-extent of the smallest centred cube holding the mesh with ``margin_voxels`` of a
    ``res``^3 grid around it: max |coordinate| * (1 + 2 margin / (res - 1))."""
    m = float(np.abs(mesh.vertices).max())
    return m * (1.0 + 2.0 * margin_voxels / (res - 1))


def chord_midpoints(mesh: trimesh.Trimesh, n: int = 20000, seed: int = 0) -> np.ndarray:
    """Points (M,3) halfway through the solid: for ``n`` area-uniform surface samples, the middle of
    the chord from the sample along its inward normal to where that ray leaves the solid (Embree
    through trimesh). Every one lies inside the mesh, at depth half the local thickness."""
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nrm = mesh.face_normals[face]
    org = pts - 1e-5 * nrm
    tri, ray, loc = mesh.ray.intersects_id(org, -nrm, multiple_hits=False, return_locations=True)
    return (0.5 * (org[ray] + loc)).astype(np.float32)


def lost_fraction(grid: GridSDF, midpoints: np.ndarray) -> float:
    """Fraction of ``chord_midpoints`` the grid puts outside (f > 0): the part of the solid too thin
    for the grid's resolution (trilinear values between samples miss it)."""
    with torch.no_grad():
        f = grid(torch.as_tensor(midpoints, dtype=torch.float32)).numpy()
    return float((f > 0).mean())


def fit_mesh_grid(mesh: trimesh.Trimesh, max_lost: float = 0.01,
                  resolutions: tuple[int, ...] = FIT_RESOLUTIONS) -> tuple[GridSDF, dict]:
    """The GT SDF on only the grid the scene requires: the cube fitted to the mesh
    (``fitted_bound``), at the first resolution of ``resolutions`` whose ``lost_fraction`` is at most
    ``max_lost`` (else the last). Returns the grid and {res, bound, voxel, lost, tried}."""
    mids = chord_midpoints(mesh)
    tried = {}
    for res in resolutions:
        grid = mesh_to_grid(mesh, res=res, bound=fitted_bound(mesh, res))
        tried[res] = lost_fraction(grid, mids)
        if tried[res] <= max_lost:
            break
    return grid, {"res": grid.res, "bound": grid.bound, "voxel": grid.voxel, "lost": tried[grid.res],
                  "tried": {str(k): v for k, v in tried.items()}}
