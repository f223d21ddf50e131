"""Analytic SDFs (closed-form truth for tests and the built-in benchmark shapes).

All work in the dtype/device of the input points (float64 for ground truth). Exact distances
except where noted: CSG intersection/difference give lower bounds of the distance (still
1-Lipschitz, zero set exact); ``Scaled`` multiplies the field, so |grad f| = factor.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.base import SDF


def _vec(v: Sequence[float] | np.ndarray, x: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(np.asarray(v, dtype=np.float64), dtype=x.dtype, device=x.device)


class Sphere(SDF):
    """|x - center| - radius."""

    def __init__(self, center: Sequence[float] = (0.0, 0.0, 0.0), radius: float = 0.5):
        if radius <= 0:
            raise LtraceError(f"sphere radius must be positive, got {radius}")
        self.center, self.radius = np.asarray(center, float), float(radius)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.linalg.norm(x - _vec(self.center, x), dim=-1) - self.radius


class Box(SDF):
    """Axis-aligned box with half-extents ``half`` around ``center`` (exact inside and out)."""

    def __init__(self, center: Sequence[float] = (0.0, 0.0, 0.0), half: Sequence[float] = (0.3, 0.3, 0.3)):
        if min(half) <= 0:
            raise LtraceError(f"box half-extents must be positive, got {tuple(half)}")
        self.center, self.half = np.asarray(center, float), np.asarray(half, float)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        q = (x - _vec(self.center, x)).abs() - _vec(self.half, x)
        outside = torch.linalg.norm(q.clamp(min=0.0), dim=-1)
        inside = q.max(dim=-1).values.clamp(max=0.0)
        return outside + inside


class Torus(SDF):
    """Torus around the local +Z axis through ``center``: major radius R, tube radius r."""

    def __init__(self, center: Sequence[float] = (0.0, 0.0, 0.0), major: float = 0.4, minor: float = 0.12):
        if not 0 < minor < major:
            raise LtraceError(f"torus needs 0 < minor < major, got {minor}, {major}")
        self.center, self.major, self.minor = np.asarray(center, float), float(major), float(minor)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        p = x - _vec(self.center, x)
        ring = torch.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2) - self.major
        return torch.sqrt(ring**2 + p[:, 2] ** 2) - self.minor


class Plane(SDF):
    """Half-space boundary: n.x - offset with unit normal n (outside where n.x > offset)."""

    def __init__(self, normal: Sequence[float] = (0.0, 0.0, 1.0), offset: float = 0.0):
        n = np.asarray(normal, float)
        norm = np.linalg.norm(n)
        if norm == 0:
            raise LtraceError("plane normal must be non-zero")
        self.normal, self.offset = n / norm, float(offset)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return x @ _vec(self.normal, x) - self.offset


class Capsule(SDF):
    """Segment a-b swept by a ball of radius r."""

    def __init__(self, a: Sequence[float], b: Sequence[float], radius: float):
        if radius <= 0:
            raise LtraceError(f"capsule radius must be positive, got {radius}")
        self.a, self.b, self.radius = np.asarray(a, float), np.asarray(b, float), float(radius)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        a, b = _vec(self.a, x), _vec(self.b, x)
        ab = b - a
        h = (((x - a) @ ab) / (ab @ ab).clamp(min=1e-30)).clamp(0.0, 1.0)
        return torch.linalg.norm(x - a - h[:, None] * ab, dim=-1) - self.radius


class Transformed(SDF):
    """``inner`` moved by a rotation R (3,3) and translation t: f(R^T (x - t)). Exact."""

    def __init__(self, inner: SDF, rotation: np.ndarray | None = None, translation: Sequence[float] = (0, 0, 0)):
        rot = np.eye(3) if rotation is None else np.asarray(rotation, float)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9):
            raise LtraceError("Transformed needs an orthonormal 3x3 rotation")
        self.inner, self.rotation, self.translation = inner, rot, np.asarray(translation, float)
        self.lipschitz = inner.lipschitz

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner((x - _vec(self.translation, x)) @ _vec(self.rotation, x))


class Union(SDF):
    """min of the parts (exact outside when the parts' SDFs are exact)."""

    def __init__(self, *parts: SDF):
        if not parts:
            raise LtraceError("Union needs at least one part")
        self.parts = parts
        self.lipschitz = max(p.lipschitz for p in parts)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([p(x) for p in self.parts]).min(dim=0).values


class Intersection(SDF):
    """max of the parts (a distance lower bound; exact zero set)."""

    def __init__(self, *parts: SDF):
        if not parts:
            raise LtraceError("Intersection needs at least one part")
        self.parts = parts
        self.lipschitz = max(p.lipschitz for p in parts)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([p(x) for p in self.parts]).max(dim=0).values


class Difference(SDF):
    """a minus b: max(f_a, -f_b) (a distance lower bound; exact zero set)."""

    def __init__(self, a: SDF, b: SDF):
        self.a, self.b = a, b
        self.lipschitz = max(a.lipschitz, b.lipschitz)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.maximum(self.a(x), -self.b(x))


class Shell(SDF):
    """A shell of the given thickness around the zero set of ``inner``: |f| - thickness / 2."""

    def __init__(self, inner: SDF, thickness: float):
        if thickness <= 0:
            raise LtraceError(f"shell thickness must be positive, got {thickness}")
        self.inner, self.thickness = inner, float(thickness)
        self.lipschitz = inner.lipschitz

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner(x).abs() - 0.5 * self.thickness


class Scaled(SDF):
    """factor * f: same zero set, |grad| = factor (overshoots when factor > 1)."""

    def __init__(self, inner: SDF, factor: float):
        if factor <= 0:
            raise LtraceError(f"scale factor must be positive, got {factor}")
        self.inner, self.factor = inner, float(factor)
        self.lipschitz = inner.lipschitz * self.factor

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.factor * self.inner(x)


def rotation_about(axis: Sequence[float], angle_deg: float) -> np.ndarray:
    """Rotation matrix (3,3) about ``axis`` by ``angle_deg`` degrees (Rodrigues)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    th = np.deg2rad(angle_deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)


def torus_box_scene() -> SDF:
    """The FEASIBILITY-KERNELS workload: a torus (R=0.4, r=0.12) tilted 60 deg at (-0.3,0,0)
    and a disjoint box (half 0.18,0.35,0.25) at (0.5,-0.05,0.05); exact union."""
    torus = Transformed(Torus(major=0.4, minor=0.12), rotation_about((1, 0, 0), 60.0), (-0.3, 0.0, 0.0))
    box = Box(center=(0.5, -0.05, 0.05), half=(0.18, 0.35, 0.25))
    return Union(torus, box)
