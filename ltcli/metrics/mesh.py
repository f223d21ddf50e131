"""Mesh metrics: Chamfer-L1, normal consistency and F-score between a predicted and a
ground-truth triangle mesh, from point-to-surface distances of area-uniform samples.

Both meshes are in one frame and one unit (the dataset's normalized frame, or the GT mesh's
units); distances are reported in that unit and Chamfer also as a percentage of the GT
bounding diameter (the diagonal of its axis-aligned bounding box), so numbers compare across scenes.

For n samples on each surface (area-uniform, seeded), with d(x, M) the distance from x to the
closest point of mesh M (a point on a triangle, not the nearest sample; see ``SurfaceIndex``):

- accuracy = mean over pred samples of d(x, GT); completeness = mean over GT samples of d(x, pred)
- **Chamfer-L1** = (accuracy + completeness) / 2 (plain distances, not squared)
- **normal consistency** = mean over both directions of |n(x) . n(closest point)| with face
  normals, orientation-free (1 = same tangent planes)
- **F-score** at threshold tau (default 1 % of the GT bounding diameter):
  precision = fraction of pred samples with d < tau, recall = same for GT samples,
  F = 2PR / (P + R) (0 when both are 0).

Statistical error: the metrics are Monte-Carlo means over n samples per side, so each comes
with its standard error (``*_se``): std(d)/sqrt(n) for accuracy and completeness, their
combination for Chamfer, sqrt(p(1-p)/n) for precision and recall and the first-order
(delta-method) propagation for F. At the default n = 50,000 the Chamfer standard error is
about 0.2-0.5 % of its value (std(d) ~ 0.5-1 x mean(d) on fitted meshes).

Observed surface: given the training cameras, each side keeps only the samples some camera
sees on its own mesh (``ltcli.metrics.observed``), and the kept samples are compared with the
whole other mesh — the DTU protocol's restriction to what the images constrain. The fractions
kept are reported (``observed_fraction_pred`` / ``_gt``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import trimesh
from numba import njit, prange
from scipy.spatial import cKDTree

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.metrics.observed import observed_mask

DEFAULT_SAMPLES = 50_000
DEFAULT_THRESHOLD_FRACTION = 0.01
INDEX_SAMPLES = 200_000
CANDIDATES = 24


@dataclass(frozen=True)
class MeshMetrics:
    """Mesh comparison; distances in mesh units, ``*_pct`` in % of ``gt_diagonal``; ``*_se``
    are standard errors of the Monte-Carlo estimates (same units as the metric)."""

    chamfer_l1: float
    chamfer_l1_pct: float
    chamfer_l1_se: float
    accuracy: float
    completeness: float
    normal_consistency: float
    normal_consistency_se: float
    fscore: float
    fscore_se: float
    precision: float
    recall: float
    threshold: float
    gt_diagonal: float
    n_samples: int
    observed_fraction_pred: float | None = None
    observed_fraction_gt: float | None = None

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@njit(inline="always", cache=True)
def _ratio(a: float, b: float) -> float:
    """a / b, and 0 for b == 0 (an edge of zero length: its start point is its closest point)."""
    return a / b if b != 0.0 else 0.0


@njit(cache=True)
def _point_triangle_sq(p: np.ndarray, t: np.ndarray) -> float:
    """Squared distance from p (3,) to the triangle t (3, 3) (Ericson, Real-Time Collision
    Detection 5.1.5: the Voronoi region of p decides the closest feature), in scalars;
    a degenerate triangle (zero-length edge, zero area) gives the distance to one of its points
    (an upper bound, finite: its non-degenerate neighbours on a mesh hold the closest point)."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = p[0] - ax, p[1] - ay, p[2] - az
    d1, d2 = abx * apx + aby * apy + abz * apz, acx * apx + acy * apy + acz * apz
    bpx, bpy, bpz = apx - abx, apy - aby, apz - abz
    d3, d4 = abx * bpx + aby * bpy + abz * bpz, acx * bpx + acy * bpy + acz * bpz
    cpx, cpy, cpz = apx - acx, apy - acy, apz - acz
    d5, d6 = abx * cpx + aby * cpy + abz * cpz, acx * cpx + acy * cpy + acz * cpz
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
    if d1 <= 0.0 and d2 <= 0.0:                                   # vertex a
        v, w = 0.0, 0.0
    elif d3 >= 0.0 and d4 <= d3:                                  # vertex b
        v, w = 1.0, 0.0
    elif d6 >= 0.0 and d5 <= d6:                                  # vertex c
        v, w = 0.0, 1.0
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:                   # edge ab
        v, w = _ratio(d1, d1 - d3), 0.0
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:                   # edge ac
        v, w = 0.0, _ratio(d2, d2 - d6)
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:         # edge bc
        w = _ratio(d4 - d3, (d4 - d3) + (d5 - d6))
        v = 1.0 - w
    elif va + vb + vc > 0.0:                                      # inside the face
        den = 1.0 / (va + vb + vc)
        v, w = vb * den, vc * den
    else:                                                         # degenerate (zero-area) face:
        return min(apx * apx + apy * apy + apz * apz,             # its nearest corner (its
                   bpx * bpx + bpy * bpy + bpz * bpz,             # neighbours hold the closer
                   cpx * cpx + cpy * cpy + cpz * cpz)             # points, if any)
    ex, ey, ez = apx - v * abx - w * acx, apy - v * aby - w * acy, apz - v * abz - w * acz
    return ex * ex + ey * ey + ez * ez


@njit(parallel=True, cache=True)
def _nearest_candidate(points: np.ndarray, tris: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points (n, 3), triangles (F, 3, 3) and candidate faces (n, k): the distance (n,) to the
    closest candidate triangle and its face index (n,)."""
    n, k = cand.shape
    dist = np.empty(n)
    best = np.empty(n, np.int64)
    for i in prange(n):
        dmin, fmin = np.inf, -1
        for j in range(k):
            f = cand[i, j]
            d = _point_triangle_sq(points[i], tris[f])
            if d < dmin:
                dmin, fmin = d, f
        dist[i], best[i] = np.sqrt(dmin), fmin
    return dist, best


class SurfaceIndex:
    """Closest points on a triangle mesh, fast: a k-d tree over candidate points tagged with
    their faces (every face's centroid and its three corners, so that a point near an edge or a
    vertex finds every face around it, plus ``n_index`` area-uniform samples, so that large faces
    are represented too); a query takes the faces of the ``k`` nearest candidates and returns the
    exact closest point among those triangles (a Numba kernel).

    The result is exact whenever the true closest triangle is among the candidates; otherwise it
    is at most the distance to the nearest candidate point, i.e. too large by less than the
    candidates' covering radius (~ sqrt(area / n_index)). The tests compare it with trimesh's
    exhaustive ``closest_point``."""

    def __init__(self, mesh: trimesh.Trimesh, n_index: int = INDEX_SAMPLES, seed: int = 0) -> None:
        area = mesh.area_faces                                       # (near-)zero-area faces hold no
        self.kept = np.flatnonzero(area > 1e-10 * area.mean())        # surface and no reliable normal
        self.triangles = np.ascontiguousarray(mesh.triangles[self.kept], np.float64)   # (F', 3, 3)
        n_f = len(self.triangles)
        pts, face = trimesh.sample.sample_surface(mesh, n_index, seed=seed)
        position = np.full(len(mesh.faces), -1, np.int64)
        position[self.kept] = np.arange(n_f)
        corners = self.triangles.reshape(-1, 3)
        self.face_of = np.concatenate([np.arange(n_f), np.repeat(np.arange(n_f), 3), position[np.asarray(face)]])
        self.tree = cKDTree(np.concatenate([self.triangles.mean(1), corners, np.asarray(pts)]))

    def query(self, points: np.ndarray, k: int = CANDIDATES) -> tuple[np.ndarray, np.ndarray]:
        """Distance (n,) from each of ``points`` (n, 3) to the mesh and the index (n,) of the face
        holding the closest point."""
        points = np.ascontiguousarray(points, np.float64)
        _, nn = self.tree.query(points, k=min(k, self.tree.n))
        cand = np.ascontiguousarray(self.face_of[nn.reshape(len(points), -1)])
        dist, best = _nearest_candidate(points, self.triangles, cand)
        return dist, self.kept[best]


def _check(mesh: trimesh.Trimesh, what: str) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or mesh.area <= 0:
        raise LtraceError(f"mesh metrics: the {what} mesh is empty or has zero area")
    if not np.isfinite(mesh.vertices).all():
        raise LtraceError(f"mesh metrics: the {what} mesh has NaN or inf vertices")


def _sample(mesh: trimesh.Trimesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform points (n, 3) and their face normals (n, 3)."""
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals[face])


def _to_surface(points: np.ndarray, mesh: trimesh.Trimesh, n_index: int, seed: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n,) from each point to ``mesh`` and the face normal there (n, 3)."""
    d, face = SurfaceIndex(mesh, n_index, seed).query(points)
    return d, np.asarray(mesh.face_normals[face])


def _se(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _paired_samples(pred: trimesh.Trimesh, gt: trimesh.Trimesh, n_samples: int, seed: int, index_samples: int,
                    cameras: list[Camera] | None) -> dict[str, Any]:
    """The per-sample quantities every metric is a mean of: for each side ("pred", "gt") its
    samples (m, 3), their distances (m,) to the other mesh and the |cos| (m,) of the two face
    normals there, only the observed samples when ``cameras`` are given; plus the kept fractions."""
    _check(pred, "predicted")
    _check(gt, "ground-truth")
    if n_samples < 1:
        raise LtraceError(f"mesh metrics: n_samples must be >= 1, got {n_samples}")
    p_pts, p_nrm = _sample(pred, n_samples, seed)
    g_pts, g_nrm = _sample(gt, n_samples, seed + 1)
    frac_p = frac_g = None
    if cameras is not None:
        keep_p, keep_g = observed_mask(pred, p_pts, cameras), observed_mask(gt, g_pts, cameras)
        if not keep_p.any() or not keep_g.any():
            raise LtraceError("mesh metrics: the cameras observe none of the "
                              + ("predicted" if not keep_p.any() else "ground-truth") + " mesh")
        frac_p, frac_g = float(keep_p.mean()), float(keep_g.mean())
        p_pts, p_nrm, g_pts, g_nrm = p_pts[keep_p], p_nrm[keep_p], g_pts[keep_g], g_nrm[keep_g]
    d_pg, n_pg = _to_surface(p_pts, gt, index_samples, seed + 2)
    d_gp, n_gp = _to_surface(g_pts, pred, index_samples, seed + 3)
    return {"pred": (p_pts, d_pg, np.abs((p_nrm * n_pg).sum(1))), "gt": (g_pts, d_gp, np.abs((g_nrm * n_gp).sum(1))),
            "frac_pred": frac_p, "frac_gt": frac_g}


def mesh_metrics(pred: trimesh.Trimesh, gt: trimesh.Trimesh, *, n_samples: int = DEFAULT_SAMPLES,
                 threshold: float | None = None, seed: int = 0, index_samples: int = INDEX_SAMPLES,
                 cameras: list[Camera] | None = None) -> MeshMetrics:
    """Compare ``pred`` with ``gt`` (see the module docstring). ``threshold`` in mesh units
    (default 1 % of the GT bounding diameter); ``seed`` fixes the surface samples;
    ``index_samples`` per mesh for the closest-point candidates (``SurfaceIndex``);
    ``cameras`` (same frame): score only the observed surface of each mesh."""
    _check(gt, "ground-truth")
    diag = float(np.linalg.norm(gt.extents))
    tau = DEFAULT_THRESHOLD_FRACTION * diag if threshold is None else float(threshold)
    if not tau > 0:
        raise LtraceError(f"mesh metrics: the F-score threshold must be > 0, got {tau}")
    s = _paired_samples(pred, gt, n_samples, seed, index_samples, cameras)
    (_, d_pg, cos_p), (_, d_gp, cos_g) = s["pred"], s["gt"]
    acc, comp = float(d_pg.mean()), float(d_gp.mean())
    nc = 0.5 * (cos_p.mean() + cos_g.mean())
    prec, rec = float((d_pg < tau).mean()), float((d_gp < tau).mean())
    f = 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec)
    se_p, se_r = np.sqrt(prec * (1 - prec) / len(d_pg)), np.sqrt(rec * (1 - rec) / len(d_gp))
    f_se = 0.0 if prec + rec == 0 else 2 * np.hypot(rec ** 2 * se_p, prec ** 2 * se_r) / (prec + rec) ** 2
    cd = 0.5 * (acc + comp)
    return MeshMetrics(chamfer_l1=cd, chamfer_l1_pct=100.0 * cd / diag,
                       chamfer_l1_se=0.5 * float(np.hypot(_se(d_pg), _se(d_gp))), accuracy=acc, completeness=comp,
                       normal_consistency=float(nc), normal_consistency_se=0.5 * float(np.hypot(_se(cos_p), _se(cos_g))),
                       fscore=f, fscore_se=float(f_se), precision=prec, recall=rec, threshold=tau,
                       gt_diagonal=diag, n_samples=n_samples,
                       observed_fraction_pred=s["frac_pred"], observed_fraction_gt=s["frac_gt"])


def region_shares(pred: trimesh.Trimesh, gt: trimesh.Trimesh, regions: dict[str, list[tuple[np.ndarray, np.ndarray]]],
                  *, n_samples: int = DEFAULT_SAMPLES, seed: int = 0, index_samples: int = INDEX_SAMPLES
                  ) -> dict[str, dict[str, float]]:
    """Where the whole-mesh Chamfer and normal-consistency deficit come from: for each named
    region (a union of axis-aligned boxes, (lo (3,), hi (3,)) corners in the meshes' frame) the
    share of each mesh's samples inside it (``gt_share``, ``pred_share``), its part of
    ``chamfer_l1_pct`` and its part of ``1 - normal_consistency`` (``nc_deficit``). The parts
    of disjoint regions that cover the box of both meshes sum to those whole-mesh values, with
    the same samples as :func:`mesh_metrics` at the same ``seed``."""
    _check(gt, "ground-truth")
    diag = float(np.linalg.norm(gt.extents))
    s = _paired_samples(pred, gt, n_samples, seed, index_samples, None)
    out: dict[str, dict[str, float]] = {}
    for name, boxes in regions.items():
        part = {"chamfer_l1_pct": 0.0, "nc_deficit": 0.0}
        for side, (pts, d, cos) in ((k, s[k]) for k in ("gt", "pred")):
            inside = np.zeros(len(pts), bool)
            for lo, hi in boxes:
                inside |= np.all((pts >= np.asarray(lo)) & (pts <= np.asarray(hi)), axis=1)
            part[f"{side}_share"] = float(inside.mean())
            part["chamfer_l1_pct"] += 100.0 * 0.5 * float(d[inside].sum()) / len(d) / diag
            part["nc_deficit"] += 0.5 * float((1.0 - cos[inside]).sum()) / len(cos)
        out[name] = part
    return out
