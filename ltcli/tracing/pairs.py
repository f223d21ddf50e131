"""Front-facing (point, light) pairs and their per-ray setup, shared by every L-Tracing backend.

Both the torch reference and the Numba kernel march exactly these float32 inputs, so their
decisions can be compared ray by ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ltcli.tracing.params import LTraceParams, iteration_bound, start_distances


@dataclass
class RayPairs:
    """M front-facing shadow rays of a (P points) x (L lights) block.

    pi, li: (M,) int64 point / light index; r0: (M,) float32 start distance T;
    cos: (M,) float32 n.w in (0, 1]; budget: (M,) int32 step budget;
    slack: (M,) float32 clip(-f(x), 0, radius), how far x lies inside the zero set (the converge
    rule's tangent-plane test predicts f(p) = r n.w + f(x); points deeper than ``radius`` are
    not treated as surface points).
    """

    pi: np.ndarray
    li: np.ndarray
    r0: np.ndarray
    cos: np.ndarray
    budget: np.ndarray
    slack: np.ndarray

    @property
    def m(self) -> int:
        return int(self.pi.shape[0])


def front_facing_cos(normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """n.w for normals (P,3) and light directions (L,3) -> (P, L) float64 (explicit sum order)."""
    n = normals.astype(np.float64)
    w = dirs.astype(np.float64)
    return n[:, None, 0] * w[None, :, 0] + n[:, None, 1] * w[None, :, 1] + n[:, None, 2] * w[None, :, 2]


def make_pairs(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, params: LTraceParams,
               fx: np.ndarray | None = None, box: float | None = None) -> RayPairs:
    """Pairs with n.w > 0 of points (P,3), unit normals (P,3), unit light directions (L,3);
    fx (P,) the SDF at the points (None: taken as 0); box: a grid SDF's half-extent
    (``params.start_distances``)."""
    cos = front_facing_cos(normals, dirs)
    pi, li = np.nonzero(cos > 0)
    c = cos[pi, li]
    t0 = start_distances(points[pi], dirs[li], params, box)
    budget = np.full(pi.shape[0], params.iters, dtype=np.int32)
    if params.adaptive is not None:
        nb = np.minimum(iteration_bound(params.adaptive, t0, np.minimum(c, 1.0)) + 1, params.adaptive_cap)
        budget = np.maximum(budget, nb).astype(np.int32)
    slack = np.zeros(pi.shape[0], np.float32) if fx is None else np.clip(-fx[pi], 0, params.radius).astype(np.float32)
    return RayPairs(pi=pi, li=li, r0=t0.astype(np.float32), cos=c.astype(np.float32), budget=budget, slack=slack)
