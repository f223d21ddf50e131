"""Mesh building blocks for the synthetic scenes: parts, a voxel mesher, procedural albedo.

Everything is in the world frame of the renders (+Z up, the object inside the unit sphere),
lengths in world units. Albedo is linear RGB (Rec.709) in [ALBEDO_MIN, ALBEDO_MAX] per vertex;
Mitsuba interpolates it barycentrically (``mesh_attribute``), so its spatial detail is bounded by
the tessellation (parts are subdivided to at most ``EDGE`` long edges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

ALBEDO_MIN, ALBEDO_MAX = 0.03, 0.8
EDGE = 0.03  # longest edge after subdivision, world units


@dataclass
class Part:
    """One material region of a scene.

    vertices (V, 3) float64 world; faces (F, 3) int64, counter-clockwise seen from outside;
    albedo (V, 3) float64 linear RGB. ``bsdf`` is "principled" (Mitsuba's Disney BSDF, metallic 0,
    with ``roughness`` and ``specular``; base_color = albedo) or "diffuse" (Lambertian; tests).
    (Mitsuba's roughplastic cannot take a per-vertex albedo: it needs the texture's mean.) ``smooth``: interpolate vertex normals (curved
    parts) instead of flat face normals (blocky parts).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray
    bsdf: str = "principled"
    roughness: float = 0.5
    specular: float = 0.5
    smooth: bool = False

    def material(self) -> dict:
        """JSON-able description of the material (for gt/material.json)."""
        return {"name": self.name, "bsdf": self.bsdf, "roughness": self.roughness,
                "specular": self.specular if self.bsdf == "principled" else None,
                "shading_normals": "smooth" if self.smooth else "flat",
                "albedo": "per-vertex, procedural (linear RGB)",
                "albedo_min": float(self.albedo.min()), "albedo_max": float(self.albedo.max())}


def subdivided(mesh: trimesh.Trimesh, edge: float = EDGE) -> trimesh.Trimesh:
    """Midpoint-subdivide until every edge is <= ``edge`` (keeps a watertight mesh watertight)."""
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=edge)
    return trimesh.Trimesh(v, f, process=True)


def procedural_albedo(points: np.ndarray, base: np.ndarray, accent: np.ndarray, freq: float,
                      seed: int) -> np.ndarray:
    """Smooth stripes-and-blobs pattern mixing two linear RGB colors at 3-D ``points`` (N, 3).

    ``freq``: spatial frequency in cycles per world unit. Output (N, 3) clipped to
    [ALBEDO_MIN, ALBEDO_MAX].
    """
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(3, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    s = np.sin(2 * np.pi * freq * points @ dirs.T + phase)          # (N, 3)
    t = 0.5 + 0.5 * np.tanh(3.0 * (s[:, 0] + 0.6 * s[:, 1] * s[:, 2]))
    col = (1 - t)[:, None] * np.asarray(base)[None] + t[:, None] * np.asarray(accent)[None]
    return np.clip(col, ALBEDO_MIN, ALBEDO_MAX)


def part_from_mesh(name: str, mesh: trimesh.Trimesh, base, accent, *, freq: float = 4.0, seed: int = 0,
                   edge: float = EDGE, **material) -> Part:
    """Subdivide ``mesh`` and paint it with :func:`procedural_albedo`."""
    m = subdivided(mesh, edge)
    alb = procedural_albedo(m.vertices, np.asarray(base, float), np.asarray(accent, float), freq, seed)
    return Part(name, np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), alb, **material)


# 6 face directions of a voxel: (axis, sign)
_DIRS = [(a, s) for a in range(3) for s in (-1, 1)]


def voxel_surface(occ: np.ndarray, labels: np.ndarray, size: float, origin: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed boundary surface of a voxel set, welded on the voxel lattice.

    occ (X, Y, Z) bool; labels (X, Y, Z) int (the part of each voxel); voxel (i, j, k) spans
    origin + size * [i, i+1] x [j, j+1] x [k, k+1]. Returns vertices (V, 3) float64, faces (F, 3)
    int64 (outward, two triangles per exposed voxel face) and face_labels (F,). The surface is
    watertight when no two voxels touch only along an edge or a corner.
    """
    pad = np.pad(occ, 1)
    quads, quad_labels = [], []
    for axis, sign in _DIRS:
        nb = np.roll(pad, -sign, axis=axis)[1:-1, 1:-1, 1:-1]
        ijk = np.argwhere(occ & ~nb)                                     # (n, 3) voxels with this face exposed
        u, w = (axis + 1) % 3, (axis + 2) % 3  # u x w = +axis
        if sign < 0:
            u, w = w, u  # keep the quad counter-clockwise seen from outside
        base = ijk.copy()
        base[:, axis] += 1 if sign > 0 else 0
        c0 = base
        c1 = base.copy(); c1[:, u] += 1
        c2 = c1.copy(); c2[:, w] += 1
        c3 = base.copy(); c3[:, w] += 1
        quads.append(np.stack([c0, c1, c2, c3], axis=1))                 # (n, 4, 3) lattice corners
        quad_labels.append(labels[tuple(ijk.T)])
    q = np.concatenate(quads)
    ql = np.concatenate(quad_labels)
    corners, inv = np.unique(q.reshape(-1, 3), axis=0, return_inverse=True)
    idx = inv.reshape(-1, 4)
    faces = np.concatenate([idx[:, [0, 1, 2]], idx[:, [0, 2, 3]]])
    face_labels = np.concatenate([ql, ql])
    vertices = np.asarray(origin, float)[None] + size * corners.astype(float)
    return vertices, faces.astype(np.int64), face_labels
