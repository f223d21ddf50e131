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
        uv, depth = cam.project(pts[todo])
        with np.errstate(invalid="ignore"):
            inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        todo = todo[inside]
        if len(todo) == 0:
            continue
        delta = pts[todo] - cam.center
        dist = np.linalg.norm(delta, axis=1)
        _, t, _ = caster.first_hit(np.broadcast_to(cam.center, delta.shape), delta / dist[:, None])
        seen[todo] = t >= dist - tol
    return seen


def crop_to_observed(mesh: trimesh.Trimesh, cameras: list[Camera], *, tol: float = DEFAULT_TOLERANCE) -> trimesh.Trimesh:
    """The faces of ``mesh`` whose centroid at least one of ``cameras`` sees (:func:`observed_mask`),
    as a new mesh (unreferenced vertices dropped, vertex attributes kept). Raises ValueError when
    no face is seen."""
    seen = observed_mask(mesh, mesh.triangles_center, cameras, tol=tol)
    if not seen.any():
        raise ValueError("no face of the mesh is seen by the cameras")
    return mesh.submesh([np.flatnonzero(seen)], append=True)
