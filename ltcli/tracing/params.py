"""L-Tracing parameters, per-ray start distances, the supplementary's iteration bound, status codes.

A shadow ray for surface point x (unit normal n) and light direction w (unit, world frame,
pointing from x toward the light) is traced *toward* x: it starts at p = x + T w and marches
p = x + r w with r <- r - relax * f(p) / lipschitz. r is the remaining distance to x.

Start distance T (``start``):
- ``None`` (ltrace default): where the ray leaves the bounding sphere |p| = ``sphere_radius``
  = 1.05 (the object lies inside the unit sphere, so the march starts outside every surface),
  or a grid SDF's box, when that comes first (no surface lies outside the box);
- a number s: T = s, the paper's official code (s = 0.5: "about out of the bounding sphere").

Termination (the decision), ``rule``:
- ``"paper"``: the official code exactly: march N steps, visible iff r - f <= ``offset`` (the
  march arrives within ``offset`` = 1e-3 of x) at some step; everything else is occluded
  (no hit test: a march stuck on a surface simply never arrives).
- ``"converge"`` (default): classify a march by where it converges:
  * arrival (r - f <= offset): visible;
  * a hit (f < ``eps``) at remaining distance r <= ``radius``, or one consistent with x's
    tangent plane (the test below): the march converged onto the surface *at x itself* (x's
    own surface, reached a little early because x is not exactly on the zero set, because of
    grid error, or because the light grazes the surface) -> visible; any other hit -> occluded;
  * after the budget of steps, a march still in flight is visible iff it is within
    ``radius`` of x, or its last free-space ball is consistent with converging onto x's own
    tangent plane,
    f(p) >= (1 - ``delta``) * r * (n.w) + min(f(x), 0): the nearest surface to p is no closer
    than the tangent plane at x (shifted by f(x) when x lies slightly inside the zero set), so
    nothing nearer than x's own surface lies around the ray, and the march is
    on the linear convergence toward x (rate 1 - sin(phi), sin(phi) = n.w) that the
    supplementary proves; a march converging onto an occluder has f << r (n.w) instead;
  * a march that fails that test gets a final check of its remaining segment (``tail`` > 0):
    at most ``tail`` more steps of max(f, h), h = r / ``tail`` (r at the timeout): sphere
    tracing with a minimum step, which finishes the segment even where the ray runs parallel
    to a surface a fraction of a voxel away (the march that stalls there needs r / f steps).
    A sample with f < ``eps`` is a hit, classified as above; reaching x is visible
    (TIMEOUT_VISIBLE). Between consecutive samples j, j+1 an occluder can only hide if its chord
    along the ray is at most h - f_j - f_{j+1}, so only occluders thinner than h along the ray
    are missed. ``tail`` = 0 ends such a march as occluded.

``adaptive`` q: each ray gets its own budget, max(``iters``, min(N + 1, ``adaptive_cap``)) with
the supplementary's bound N = ceil(log(q / eps0) / log(1 - sin(phi))), eps0 = T and
sin(phi) = n.w: grazing rays get the steps their final approach to x needs.

``relax`` w > 1: over-relaxed steps w * f with the safe fallback of Keinert et al. 2014
(if the new ball and the previous ball do not overlap, step back to a certified point and
continue with w = 1); hit/arrival tests only at validated points.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ltcli.errors import LtraceError

# per-ray status codes (uint8)
BACKFACING = 0  # n.w <= 0: not traced, visibility 0
ARRIVED = 1  # reached x within the offset: visible
HIT_SELF = 2  # converged within ``radius`` of x (converge rule): visible
HIT_OTHER = 3  # converged onto another surface: occluded
TIMEOUT_VISIBLE = 4  # budget spent, certified by x's plane or the tail check (converge rule): visible
TIMEOUT_OCCLUDED = 5  # budget spent, not certified (paper rule, or tail = 0): occluded
STATUS_NAMES = ("backfacing", "arrived", "hit_self", "hit_other", "timeout_visible", "timeout_occluded")

RULES = ("converge", "paper")


@dataclass(frozen=True)
class LTraceParams:
    """Knobs of L-Tracing (see the module docstring). Distances in normalized world units."""

    iters: int = 20
    rule: str = "converge"
    eps: float = 1e-4
    offset: float = 1e-3
    start: float | None = None
    sphere_radius: float = 1.05
    relax: float = 1.0
    adaptive: float | None = None
    adaptive_cap: int = 1024
    lipschitz: float = 1.0
    radius: float = 0.05
    delta: float = 0.3
    tail: int = 32

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise LtraceError(f"--rule must be one of {', '.join(RULES)}; got {self.rule!r}")
        if not 1 <= self.iters <= 65535:
            raise LtraceError(f"--iters must be in [1, 65535], got {self.iters}")
        if not 1.0 <= self.relax < 2.0:
            raise LtraceError(f"--relax must be in [1, 2), got {self.relax}")
        if not self.lipschitz > 0 or not math.isfinite(self.lipschitz):
            raise LtraceError(f"--lipschitz must be a positive number, got {self.lipschitz}")
        if self.start is not None and not self.start > 0:
            raise LtraceError(f"--start must be a positive distance, got {self.start}")
        if self.adaptive is not None and not self.adaptive > 0:
            raise LtraceError(f"--adaptive q must be positive, got {self.adaptive}")
        for name in ("eps", "offset", "sphere_radius", "radius"):
            if not getattr(self, name) > 0:
                raise LtraceError(f"--{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.delta < 1.0:
            raise LtraceError(f"--delta must be in [0, 1), got {self.delta}")
        if not 0 <= self.tail <= 4096:
            raise LtraceError(f"--tail must be in [0, 4096], got {self.tail}")
        if not 1 <= self.adaptive_cap <= 65535:
            raise LtraceError(f"adaptive cap must be in [1, 65535], got {self.adaptive_cap}")

    def to_dict(self) -> dict:
        return asdict(self)


def iteration_bound(q: float | np.ndarray, eps0: float | np.ndarray, sin_phi: float | np.ndarray) -> np.ndarray:
    """The supplementary's bound N = ceil(log(q / eps0) / log(1 - sin(phi))) (eq. 6), >= 0.

    After N steps toward a point on a plane (or convex surface) hit at angle phi from
    distance eps0, the remaining distance is below q. sin(phi) >= 1 gives 1 step; sin(phi) <= 0
    (no convergence) gives a huge number (clip it yourself).
    """
    q, eps0, s = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (q, eps0, sin_phi)))
    out = np.ones(q.shape, dtype=np.float64)
    ratio = np.log(np.maximum(q, 1e-300) / np.maximum(eps0, 1e-300))
    mid = (s > 0) & (s < 1) & (ratio < 0)
    with np.errstate(divide="ignore"):
        out[mid] = np.ceil(ratio[mid] / np.log1p(-s[mid]))
    out[(s <= 0) & (ratio < 0)] = np.inf
    out[ratio >= 0] = 0
    return out


def start_distances(points: np.ndarray, dirs: np.ndarray, params: LTraceParams,
                    box: float | None = None) -> np.ndarray:
    """T for points (M,3) and unit directions (M,3), float64 (M,) (module docstring).

    ``box`` b: the field has no surface outside the cube [-b, b]^3 (a ``GridSDF``'s box: its lookup
    is positive there), so the default start is where the ray leaves the sphere *or* the cube,
    whichever comes first (the steps between the two would only cross empty space)."""
    if params.start is not None:
        return np.full(points.shape[0], float(params.start))
    x = points.astype(np.float64)
    w = dirs.astype(np.float64)
    b = x[:, 0] * w[:, 0] + x[:, 1] * w[:, 1] + x[:, 2] * w[:, 2]
    cc = x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1] + x[:, 2] * x[:, 2] - params.sphere_radius**2
    disc = np.maximum(b * b - cc, 0.0)
    t = -b + np.sqrt(disc)
    if box is not None:
        for a in range(3):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = np.where(w[:, a] > 0, (box - x[:, a]) / w[:, a], np.where(w[:, a] < 0, (-box - x[:, a]) / w[:, a], np.inf))
            t = np.minimum(t, ta)
    return np.maximum(t, 0.0)
