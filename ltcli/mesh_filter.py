"""Crease-preserving mesh denoising: bilateral filtering of the face normals, then vertices moved
to fit the filtered normals.

1. **Normals** (Zheng et al. 2011, "Bilateral Normal Filtering for Mesh Denoising", its local
   scheme): each pass replaces every face normal n_i by the normalized sum over the faces j that
   share a vertex with face i (i included) of ``A_j Ws(|c_i - c_j|) Wr(|n_i - n_j|) n_j``, with
   A_j the face area, c the face centroids, Ws a Gaussian of the centroid distance with sigma the
   mean distance between such neighbours' centroids (on the input mesh), and Wr a Gaussian of
   the normal difference with sigma ``normal_sigma`` (dimensionless: |n_i - n_j| is 0.52 at
   30 degrees, 1.41 at 90). Across a crease |n_i - n_j| is large, so the faces of one side do
   not average with the other's: the filter flattens noise within a face of the solid and keeps
   its edges sharp, where a Gaussian of the SDF rounds them.
2. **Vertices** (Sun et al. 2007, "Fast and Effective Feature-Preserving Mesh Denoising", its
   vertex update): each pass moves every vertex x by the mean over its faces j of
   ``n_j (n_j . (c_j - x))``, the Jacobi steps of a least-squares fit of each face's plane to
   its filtered normal, centroids recomputed per pass. On marching cubes' slivers these steps
   fold faces over (unguarded: 0.08 % of a blocks fit's faces and 0.23 % of DTU's turned against
   their neighbours, dark specks in the renders), so a move must not turn a face more than
   ``max_turn_deg`` away from its filtered normal (nor, if it already is, further away): the
   vertices of a face that a pass's moves would turn so stay where they were in that pass,
   repeated until no face turns. At 45 degrees 0-3 faces of each bench mesh end up turned
   against their neighbours.

Frames and units: those of the mesh (the normalized frame for fitted surfaces); the normal sigma
has none. The connectivity, the vertex count and the face winding do not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh
from numba import njit, prange

from ltcli.errors import LtraceError


@dataclass(frozen=True)
class BilateralFilter:
    """Parameters of :func:`bilateral_filter`: ``normal_passes`` of normal filtering (0: the mesh
    is returned unchanged), ``normal_sigma`` the range sigma on |n_i - n_j|, ``vertex_passes`` of
    the vertex update, ``max_turn_deg`` its guard against fold-overs (180: none)."""

    normal_passes: int = 15
    normal_sigma: float = 0.3
    vertex_passes: int = 25
    max_turn_deg: float = 45.0

    def __post_init__(self) -> None:
        for name in ("normal_passes", "vertex_passes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise LtraceError(f"bilateral filter: {name} must be an integer >= 0, got {v!r}")
        if isinstance(self.normal_sigma, bool) or not isinstance(self.normal_sigma, (int, float)) \
                or not self.normal_sigma > 0:
            raise LtraceError(f"bilateral filter: normal_sigma must be > 0, got {self.normal_sigma!r}")
        if isinstance(self.max_turn_deg, bool) or not isinstance(self.max_turn_deg, (int, float)) \
                or not 0 < self.max_turn_deg <= 180:
            raise LtraceError(f"bilateral filter: max_turn_deg must be in (0, 180], got {self.max_turn_deg!r}")


def _face_geometry(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids (F, 3), unit normals (F, 3) (zero for degenerate faces) and areas (F,)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    twice_area = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, twice_area[:, None], out=np.zeros_like(cross), where=twice_area[:, None] > 0)
    return (a + b + c) / 3.0, normals, 0.5 * twice_area


def _vertex_neighbours(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR (indptr (F+1,), indices) of the faces sharing at least one vertex with each face,
    the face itself included, each once."""
    n_faces = len(faces)
    incidence = sp.csr_matrix((np.ones(3 * n_faces), (np.repeat(np.arange(n_faces), 3), faces.ravel())),
                              shape=(n_faces, n_vertices))
    shared = (incidence @ incidence.T).tocsr()
    return shared.indptr.astype(np.int64), shared.indices.astype(np.int64)


@njit(parallel=True, cache=True)
def _filter_normals(indptr: np.ndarray, indices: np.ndarray, centroids: np.ndarray, areas: np.ndarray,
                    normals: np.ndarray, sigma_s: float, sigma_r: float, passes: int) -> np.ndarray:
    """``passes`` of the bilateral normal filter (module docstring, step 1); returns (F, 3)."""
    n_faces = len(indptr) - 1
    spatial = np.empty(len(indices))
    inv_s, inv_r = 0.5 / (sigma_s * sigma_s), 0.5 / (sigma_r * sigma_r)
    for i in prange(n_faces):
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            d2 = 0.0
            for c in range(3):
                d2 += (centroids[i, c] - centroids[j, c]) ** 2
            spatial[k] = areas[j] * np.exp(-d2 * inv_s)
    cur, nxt = normals.copy(), np.empty_like(normals)
    for _ in range(passes):
        for i in prange(n_faces):
            sx = sy = sz = 0.0
            for k in range(indptr[i], indptr[i + 1]):
                j = indices[k]
                dx, dy, dz = cur[i, 0] - cur[j, 0], cur[i, 1] - cur[j, 1], cur[i, 2] - cur[j, 2]
                w = spatial[k] * np.exp(-(dx * dx + dy * dy + dz * dz) * inv_r)
                sx += w * cur[j, 0]
                sy += w * cur[j, 1]
                sz += w * cur[j, 2]
            norm = np.sqrt(sx * sx + sy * sy + sz * sz)
            if norm > 0.0:
                nxt[i, 0], nxt[i, 1], nxt[i, 2] = sx / norm, sy / norm, sz / norm
            else:
                nxt[i, 0], nxt[i, 1], nxt[i, 2] = cur[i, 0], cur[i, 1], cur[i, 2]
        cur, nxt = nxt, cur
    return cur


@njit(inline="always", cache=True)
def _cosine(pos: np.ndarray, faces: np.ndarray, f: int, normals: np.ndarray) -> float:
    """The cosine between face f's normal at positions ``pos`` and normals[f] (-1 when degenerate)."""
    a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
    ux, uy, uz = pos[b, 0] - pos[a, 0], pos[b, 1] - pos[a, 1], pos[b, 2] - pos[a, 2]
    vx, vy, vz = pos[c, 0] - pos[a, 0], pos[c, 1] - pos[a, 1], pos[c, 2] - pos[a, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    if length == 0.0:
        return -1.0
    return (nx * normals[f, 0] + ny * normals[f, 1] + nz * normals[f, 2]) / length


@njit(parallel=True, cache=True)
def _fit_vertices(vertices: np.ndarray, faces: np.ndarray, vf_indptr: np.ndarray, vf_faces: np.ndarray,
                  normals: np.ndarray, passes: int, max_turn_cos: float) -> np.ndarray:
    """``passes`` of the vertex update (module docstring, step 2), guarded: where a pass's moves
    would bring a face's cosine to its filtered normal below min(its cosine before the pass,
    ``max_turn_cos``), its vertices stay where they were for that pass. Returns (V, 3)."""
    cur, nxt = vertices.copy(), np.empty_like(vertices)
    n_faces, n_vertices = len(faces), len(vertices)
    centroids = np.empty((n_faces, 3))
    for _ in range(passes):
        for f in prange(n_faces):
            for c in range(3):
                centroids[f, c] = (cur[faces[f, 0], c] + cur[faces[f, 1], c] + cur[faces[f, 2], c]) / 3.0
        for v in prange(n_vertices):
            lo, hi = vf_indptr[v], vf_indptr[v + 1]
            dx = dy = dz = 0.0
            for k in range(lo, hi):
                f = vf_faces[k]
                t = (normals[f, 0] * (centroids[f, 0] - cur[v, 0]) + normals[f, 1] * (centroids[f, 1] - cur[v, 1])
                     + normals[f, 2] * (centroids[f, 2] - cur[v, 2]))
                dx += t * normals[f, 0]
                dy += t * normals[f, 1]
                dz += t * normals[f, 2]
            m = max(hi - lo, 1)
            nxt[v, 0], nxt[v, 1], nxt[v, 2] = cur[v, 0] + dx / m, cur[v, 1] + dy / m, cur[v, 2] + dz / m
        restored = True
        while restored:                 # each round puts a vertex back, so it ends; put back, a face
                                        # keeps its cosine, so the vertices end where no face turns
            restored = False
            for f in range(n_faces):
                if _cosine(nxt, faces, f, normals) < min(_cosine(cur, faces, f, normals), max_turn_cos):
                    for c in range(3):
                        v = faces[f, c]
                        if nxt[v, 0] != cur[v, 0] or nxt[v, 1] != cur[v, 1] or nxt[v, 2] != cur[v, 2]:
                            nxt[v, 0], nxt[v, 1], nxt[v, 2] = cur[v, 0], cur[v, 1], cur[v, 2]
                            restored = True
        cur, nxt = nxt, cur
    return cur


def bilateral_filter(mesh: trimesh.Trimesh, params: BilateralFilter = BilateralFilter()) -> trimesh.Trimesh:
    """A denoised copy of ``mesh`` (see the module docstring): same faces, moved vertices, vertex
    normals the new mesh's own (area-weighted face normals); vertex colors are not carried."""
    faces = np.asarray(mesh.faces, np.int64)
    vertices = np.asarray(mesh.vertices, np.float64)
    if params.normal_passes == 0 or len(faces) == 0:
        return trimesh.Trimesh(vertices.copy(), faces.copy(), process=False)
    centroids, normals, areas = _face_geometry(vertices, faces)
    indptr, indices = _vertex_neighbours(faces, len(vertices))
    rows = np.repeat(np.arange(len(faces)), np.diff(indptr))
    others = rows != indices
    if not others.any():
        return trimesh.Trimesh(vertices.copy(), faces.copy(), process=False)
    sigma_s = float(np.linalg.norm(centroids[rows[others]] - centroids[indices[others]], axis=1).mean())
    normals = _filter_normals(indptr, indices, centroids, areas, normals, sigma_s, params.normal_sigma,
                              params.normal_passes)
    order = np.argsort(faces.ravel(), kind="stable")
    vf_indptr = np.concatenate([[0], np.cumsum(np.bincount(faces.ravel(), minlength=len(vertices)))]).astype(np.int64)
    moved = _fit_vertices(vertices, faces, vf_indptr, (order // 3).astype(np.int64), normals, params.vertex_passes,
                          float(np.cos(np.radians(params.max_turn_deg))))
    out = trimesh.Trimesh(moved, faces.copy(), process=False)
    out.vertex_normals = np.array(out.vertex_normals)
    return out
