"""Which points of a mesh surface the training cameras observe (DTU-style evaluation).

Surfaces that no camera sees — the underside of an object photographed from the upper
hemisphere, the inside of a closed well — carry no photometric information, so no method can
reconstruct them from the images. Evaluation protocols restrict the comparison to the observed
part (DTU scores a reconstruction only inside the observation masks); ``mesh_metrics`` does the
same when it is given cameras, beside the whole-mesh numbers.

A point ``x`` on mesh ``M`` is observed by camera ``c`` when it projects inside the image (in
front of the camera) and the first hit of the ray from the camera centre towards ``x`` on ``M``
lies within ``tol`` of ``x`` (nothing of ``M`` is in between). Embree casts the rays.
"""

from __future__ import annotations

import numpy as np
import trimesh

from ltcli.cameras import Camera
from ltcli.tracing.mesh import MeshCaster

DEFAULT_TOLERANCE = 1e-3


def _seen_by(cam: Camera, pts: np.ndarray, caster: MeshCaster, tol: float) -> np.ndarray:
    """(N,) bool: which of ``pts`` (N, 3) camera ``cam`` observes (see the module docstring)."""
    seen = np.zeros(len(pts), bool)
    uv, depth = cam.project(pts)
    with np.errstate(invalid="ignore"):
        inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    idx = np.flatnonzero(inside)
    if len(idx):
        delta = pts[idx] - cam.center
        dist = np.linalg.norm(delta, axis=1)
        _, t, _ = caster.first_hit(np.broadcast_to(cam.center, delta.shape), delta / dist[:, None])
        seen[idx] = t >= dist - tol
    return seen


def observed_mask(mesh: trimesh.Trimesh, points: np.ndarray, cameras: list[Camera], *,
                  tol: float = DEFAULT_TOLERANCE, caster: MeshCaster | None = None) -> np.ndarray:
    """(N,) bool: which of ``points`` (N, 3), lying on ``mesh`` (same frame as the cameras),
    at least one of ``cameras`` sees. ``tol`` in world units (the depth slack of the hit test)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    caster = caster or MeshCaster(mesh)
    seen = np.zeros(len(pts), bool)
    for cam in cameras:
        todo = np.flatnonzero(~seen)
        if len(todo) == 0:
            break
        seen[todo] = _seen_by(cam, pts[todo], caster, tol)
    return seen


def observation_counts(mesh: trimesh.Trimesh, points: np.ndarray, cameras: list[Camera], *,
                       tol: float = DEFAULT_TOLERANCE) -> np.ndarray:
    """(N,) int: how many of ``cameras`` see each of ``points`` (N, 3) on ``mesh``."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    caster = MeshCaster(mesh)
    return np.sum([_seen_by(cam, pts, caster, tol) for cam in cameras], axis=0, dtype=np.int64)


def crop_to_observed(mesh: trimesh.Trimesh, cameras: list[Camera], *, min_views: int = 1,
                     tol: float = DEFAULT_TOLERANCE) -> trimesh.Trimesh:
    """The faces of ``mesh`` whose centroid at least ``min_views`` of ``cameras`` see, as a new
    mesh (unreferenced vertices dropped, vertex attributes kept). ``min_views`` 1 keeps the
    observed surface; 2 or more also drops surface that fewer views constrain (a point one camera
    sees has no multi-view constraint on its depth). Raises ValueError when no face is kept."""
    c = mesh.triangles_center
    keep = observed_mask(mesh, c, cameras, tol=tol) if min_views <= 1 else \
        observation_counts(mesh, c, cameras, tol=tol) >= min_views
    if not keep.any():
        raise ValueError(f"no face of the mesh is seen by {min_views} of the cameras")
    return mesh.submesh([np.flatnonzero(keep)], append=True)
