"""Putting a scene into the unit sphere: x_norm = (x_orig - center) * scale.

Ways to find the sphere (each reader picks one, see its docstring); each gives the bound as
(center (3,), radius) in source units, and the normalization maps it onto the unit sphere:

- ``mesh_sphere``: a ground-truth mesh's bounding sphere (centre of the vertices' bounding box,
  radius to the farthest vertex).
- ``visual_hull_sphere``: the bounding sphere of a *conservative* visual hull carved from masks
  on a voxel grid (a coarse pass at half resolution, then a fine pass on the first hull's box). A
  voxel survives a view when its centre projects within a square of half size r of a mask pixel
  (alpha > 0.5), r = the view's largest projected voxel half-diagonal + 1 px, rounded up; so
  every voxel that contains a piece of the object survives, and the sphere holds the object.
  Voxels that project outside an image are carved: the object is assumed seen whole in every
  view (true of NeRF-synthetic and NeRFactor renders).
- ``axes_meeting_point``: without masks or mesh, the point nearest to every optical axis (least
  squares) as the centre; the radius then comes from the format (``ngp``: its scene cube).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.ndimage

from ltcli.cameras import Camera
from ltcli.datasets.common import evenly_spaced
from ltcli.errors import LtraceError

HULL_RES = 64
HULL_MAX_VIEWS = 100      # evenly spaced views carve the hull (fewer views: a superset, still safe)
MASK_THRESHOLD = 0.5


@dataclass
class Normalization:
    """x_norm = (x_orig - center) * scale; ``method`` names how it was found."""

    scale: float
    center: np.ndarray
    method: str

    @staticmethod
    def from_sphere(center: np.ndarray, radius: float, method: str) -> "Normalization":
        """The normalization mapping the sphere (center, radius) onto the unit sphere."""
        if not (np.isfinite(radius) and radius > 0 and np.all(np.isfinite(center))):
            raise LtraceError(f"cannot normalize the scene: bad bounding sphere (radius {radius})")
        return Normalization(1.0 / float(radius), np.asarray(center, np.float64), method)

    @property
    def to_original(self) -> np.ndarray:
        """(4,4) homogeneous map normalized -> original coordinates."""
        m = np.eye(4) / self.scale
        m[:3, 3] = self.center
        m[3, 3] = 1.0
        return m

    def to_dict(self) -> dict:
        """normalization.json content (docs/contracts.md) plus the method."""
        return {"scale": self.scale, "center": self.center.tolist(), "to_original": self.to_original.tolist(),
                "method": self.method}

    def points(self, x: np.ndarray) -> np.ndarray:
        """Original -> normalized points (N,3)."""
        return (np.asarray(x, np.float64) - self.center) * self.scale

    def camera(self, cam: Camera) -> Camera:
        """The camera in the normalized frame (same rotation and intrinsics, moved centre)."""
        c2w = cam.c2w.copy()
        c2w[:3, 3] = self.points(c2w[:3, 3][None])[0]
        return cam.with_c2w(c2w)


def mesh_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Bounding sphere of mesh vertices (N,3): bbox centre, farthest-vertex radius."""
    v = np.asarray(vertices, np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise LtraceError("ground-truth mesh has no finite vertices")
    c = 0.5 * (v.min(0) + v.max(0))
    return c, float(np.linalg.norm(v - c, axis=1).max())


def axes_meeting_point(cams: list[Camera]) -> np.ndarray:
    """Least-squares point nearest to every camera's optical axis, (3,)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cams:
        d = c.c2w[:3, 2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.c2w[:3, 3]
    if np.linalg.cond(A) > 1e8:
        raise LtraceError("cannot place the object: the cameras' optical axes are (nearly) parallel")
    return np.linalg.solve(A, b)


def _carve(cams: list[Camera], fgs: list[np.ndarray], lo: np.ndarray, hi: np.ndarray,
           res: int) -> tuple[np.ndarray, float]:
    """Voxel centres (M,3) of the conservative hull in the box [lo, hi] carved by the foreground
    masks fgs (H,W) bool, and the voxel half-diagonal."""
    axes = [np.linspace(lo[k], hi[k], res + 1) for k in range(3)]
    mids = [0.5 * (a[1:] + a[:-1]) for a in axes]
    pts = np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(-1, 3)
    half = 0.5 * float(np.linalg.norm((hi - lo) / res))
    for cam, fg in zip(cams, fgs):
        uv, z = cam.project(pts)
        ok = z > 1e-9
        col = np.floor(np.where(ok, uv[:, 0], -1)).astype(np.int64)
        row = np.floor(np.where(ok, uv[:, 1], -1)).astype(np.int64)
        ok &= (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        keep = np.zeros(len(pts), bool)
        if ok.any():
            rmax = int(np.ceil(max(cam.fx, cam.fy) * half / z[ok].min() + 1.0))
            near = scipy.ndimage.maximum_filter(fg, size=2 * rmax + 1)
            keep[ok] = near[row[ok], col[ok]]
        pts = pts[keep]
        if len(pts) == 0:
            break
    return pts, half


def visual_hull_sphere(cams: list[Camera], masks: list[np.ndarray], res: int = HULL_RES) -> tuple[np.ndarray, float]:
    """(center, radius) of the bounding sphere of the conservative visual hull of masks (H,W)
    seen by cams (same order; at most HULL_MAX_VIEWS evenly spaced ones are used). Starts from
    the cube around the axes' meeting point whose half size is the nearest camera distance."""
    if not cams or len(cams) != len(masks):
        raise LtraceError("visual hull needs one mask per camera")
    pick = evenly_spaced(len(cams), HULL_MAX_VIEWS)
    cams = [cams[i] for i in pick]
    fgs = [np.asarray(masks[i]) > MASK_THRESHOLD for i in pick]
    c0 = axes_meeting_point(cams)
    R = min(float(np.linalg.norm(cam.center - c0)) for cam in cams)
    lo, hi = c0 - R, c0 + R
    for r in (max(8, res // 2), res):
        pts, half = _carve(cams, fgs, lo, hi, r)
        if len(pts) == 0:
            raise LtraceError("the masks carve away every voxel: cameras and masks disagree")
        step = (hi - lo) / r
        lo, hi = pts.min(0) - step, pts.max(0) + step
    c = 0.5 * (pts.min(0) + pts.max(0))
    return c, float(np.linalg.norm(pts - c, axis=1).max() + half)
