"""Exact ray casting against a triangle mesh with Embree (embreex): the mesh baseline and the
ground truth of the visibility benchmark. CPU only (Embree has no CUDA path).

embreex runs one query serially but releases the GIL, so rays are split across Python
threads (2 threads ~ 2x on this machine, FEASIBILITY-KERNELS.md). Shadow rays use the
``OCCLUDED`` query (any hit) from x + offset * n; embreex starts at tnear = 0, so the offset is
what prevents self-hits.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import trimesh
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from ltcli.errors import LtraceError
from ltcli.tracing.ltrace import VisibilityResult
from ltcli.tracing.pairs import front_facing_cos
from ltcli.tracing.params import ARRIVED, HIT_OTHER


class MeshCaster:
    """An Embree scene over one mesh (vertices in the normalized world frame)."""

    def __init__(self, mesh: trimesh.Trimesh, threads: int | None = None):
        if len(mesh.faces) == 0:
            raise LtraceError("mesh has no faces")
        self.mesh = mesh
        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(mesh.vertices[mesh.faces], dtype=np.float32))
        self.threads = threads or min(2, os.cpu_count() or 1)

    def _split(self, fn, n: int, chunk: int = 1 << 16):
        spans = [(s, min(s + chunk, n)) for s in range(0, n, chunk)]
        with ThreadPoolExecutor(self.threads) as ex:
            return list(ex.map(fn, spans))

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, tmax: float | np.ndarray = 1e30) -> np.ndarray:
        """Any hit along origins (N,3) + t dirs (N,3), 0 < t < tmax -> bool (N,)."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(dirs, dtype=np.float32)
        tm = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, np.float32), (o.shape[0],)))
        out = np.zeros(o.shape[0], bool)

        def run(span: tuple[int, int]) -> None:
            a, b = span
            out[a:b] = self.scene.run(o[a:b], d[a:b], dists=tm[a:b].copy(), query="OCCLUDED") >= 0

        self._split(run, o.shape[0])
        return out

    def first_hit(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest hits: hit (N,) bool, t (N,) float32 (inf on a miss), face index (N,) int64 (-1)."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(dirs, dtype=np.float32)
        t = np.full(o.shape[0], np.inf, np.float32)
        face = np.full(o.shape[0], -1, np.int64)

        def run(span: tuple[int, int]) -> None:
            a, b = span
            r = self.scene.run(o[a:b], d[a:b], query="INTERSECT", output=1)
            hit = r["primID"] >= 0
            t[a:b] = np.where(hit, r["tfar"], np.inf)
            face[a:b] = r["primID"]

        self._split(run, o.shape[0])
        return face >= 0, t, face


def mesh_visibility(caster: MeshCaster, points: np.ndarray, normals: np.ndarray, dirs: np.ndarray,
                    offset: float = 1e-3, chunk_rays: int = 1 << 22) -> VisibilityResult:
    """Exact binary visibility of L directions (L,3) from points (P,3) with unit normals (P,3):
    front-facing pairs only (n.w > 0), rays from x + offset * n. Status ARRIVED / HIT_OTHER."""
    n_pts, n_l = points.shape[0], dirs.shape[0]
    status = np.zeros((n_pts, n_l), np.uint8)
    step = max(1, chunk_rays // max(n_l, 1))
    for s in range(0, n_pts, step):
        sl = slice(s, min(s + step, n_pts))
        pi, li = np.nonzero(front_facing_cos(normals[sl], dirs) > 0)
        org = points[sl][pi] + offset * normals[sl][pi]
        occ = caster.occluded(org, dirs[li])
        status[sl][pi, li] = np.where(occ, HIT_OTHER, ARRIVED)
    return VisibilityResult(vis=(status == ARRIVED).astype(np.uint8), steps=np.zeros_like(status, np.uint16),
                            status=status)
