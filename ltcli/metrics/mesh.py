"""Mesh metrics: Chamfer-L1, normal consistency and F-score between a predicted and a
ground-truth triangle mesh, from exact point-to-surface distances of area-uniform samples.

Both meshes are in one frame and one unit (the dataset's normalized frame, or the GT mesh's
units); distances are reported in that unit and Chamfer also as a percentage of the GT
bounding-box diagonal, so numbers compare across scenes.

For n samples on each surface (area-uniform, seeded), with d(x, M) the exact distance from x
to the closest point of mesh M (``trimesh.proximity.closest_point``, not the nearest sample):

- accuracy = mean over pred samples of d(x, GT); completeness = mean over GT samples of d(x, pred)
- **Chamfer-L1** = (accuracy + completeness) / 2 (plain distances, not squared)
- **normal consistency** = mean over both directions of |n(x) . n(closest point)| with face
  normals, orientation-free (1 = same tangent planes)
- **F-score** at threshold tau (default 1 % of the GT bounding-box diagonal):
  precision = fraction of pred samples with d < tau, recall = same for GT samples,
  F = 2PR / (P + R) (0 when both are 0).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import trimesh
from rich.progress import track

from ltcli.errors import LtraceError

DEFAULT_SAMPLES = 50_000
DEFAULT_THRESHOLD_FRACTION = 0.01
_CHUNK = 5_000


@dataclass(frozen=True)
class MeshMetrics:
    """Mesh comparison; distances in mesh units, ``*_pct`` in % of ``gt_diagonal``."""

    chamfer_l1: float
    chamfer_l1_pct: float
    accuracy: float
    completeness: float
    normal_consistency: float
    fscore: float
    precision: float
    recall: float
    threshold: float
    gt_diagonal: float
    n_samples: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _check(mesh: trimesh.Trimesh, what: str) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or mesh.area <= 0:
        raise LtraceError(f"mesh metrics: the {what} mesh is empty or has zero area")
    if not np.isfinite(mesh.vertices).all():
        raise LtraceError(f"mesh metrics: the {what} mesh has NaN or inf vertices")


def _sample(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform points (n, 3) and their face normals (n, 3)."""
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals[face])


def _to_surface(points: np.ndarray, mesh: trimesh.Trimesh, label: str, progress: bool
                ) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance (n,) from each point to ``mesh`` and the face normal there (n, 3)."""
    dist = np.empty(len(points))
    normals = np.empty((len(points), 3))
    chunks = range(0, len(points), _CHUNK)
    for i in track(chunks, description=label, disable=not progress, transient=True):
        _, d, tri = trimesh.proximity.closest_point(mesh, points[i:i + _CHUNK])
        dist[i:i + _CHUNK] = d
        normals[i:i + _CHUNK] = mesh.face_normals[tri]
    return dist, normals


def mesh_metrics(pred: trimesh.Trimesh, gt: trimesh.Trimesh, *, n_samples: int = DEFAULT_SAMPLES,
                 threshold: float | None = None, seed: int = 0, progress: bool = False) -> MeshMetrics:
    """Compare ``pred`` with ``gt`` (see the module docstring). ``threshold`` in mesh units
    (default 1 % of the GT bounding-box diagonal); ``seed`` fixes the surface samples."""
    _check(pred, "predicted")
    _check(gt, "ground-truth")
    if n_samples < 1:
        raise LtraceError(f"mesh metrics: n_samples must be >= 1, got {n_samples}")
    diag = float(np.linalg.norm(gt.extents))
    tau = DEFAULT_THRESHOLD_FRACTION * diag if threshold is None else float(threshold)
    if not tau > 0:
        raise LtraceError(f"mesh metrics: the F-score threshold must be > 0, got {tau}")
    p_pts, p_nrm = _sample(pred, n_samples, seed)
    g_pts, g_nrm = _sample(gt, n_samples, seed + 1)
    d_pg, n_pg = _to_surface(p_pts, gt, "accuracy (pred -> gt)", progress)
    d_gp, n_gp = _to_surface(g_pts, pred, "completeness (gt -> pred)", progress)
    acc, comp = float(d_pg.mean()), float(d_gp.mean())
    nc = 0.5 * (np.abs((p_nrm * n_pg).sum(1)).mean() + np.abs((g_nrm * n_gp).sum(1)).mean())
    prec, rec = float((d_pg < tau).mean()), float((d_gp < tau).mean())
    f = 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec)
    cd = 0.5 * (acc + comp)
    return MeshMetrics(chamfer_l1=cd, chamfer_l1_pct=100.0 * cd / diag, accuracy=acc, completeness=comp,
                       normal_consistency=float(nc), fscore=f, precision=prec, recall=rec, threshold=tau,
                       gt_diagonal=diag, n_samples=n_samples)
