"""The one direction <-> lat-long mapping, and the light grid built on it.

World frame: right-handed, **+Z up** (the frame of Blender, NeRF-synthetic and NeRFactor).

Lat-long image of H rows x W columns, texel (i, j) = (row, column), continuous coordinates
u = (j + 0.5) / W in [0, 1) across and v = (i + 0.5) / H in [0, 1) down:

- v = 0 (top row) is +Z (up), v = 1 (bottom row) is -Z; polar angle theta = pi * v.
- azimuth phi = atan2(y, x) = 2*pi*(0.5 - u): the image centre (u = 0.5) faces +X,
  u = 0.25 faces +Y, u = 0 / 1 (the seam) faces -X, u = 0.75 faces -Y.

This is Blender's equirectangular convention (an HDRI loaded in Blender's world shader lights
a Z-up scene the same way), and NeRFactor's ``gen_light_xyz`` (column 0 at longitude +pi,
row 0 at latitude +pi/2). Mitsuba 3's ``envmap`` is Y-up with u = 0.5 facing local +Z; the
synthetic renderer gives it ``to_world = MITSUBA_ENVMAP_TO_WORLD`` so that a texel means the
same world direction there as here (pinned by a hot-texel render test).
"""

from __future__ import annotations

import numpy as np

#: Mitsuba ``envmap`` local frame -> ltrace world frame (rows: world axes in local coords).
#: local (x, y, z) -> world (z, x, y): local +Z (u=0.5) -> world +X, local +Y (top) -> +Z.
MITSUBA_ENVMAP_TO_WORLD = np.array(
    [[0.0, 0.0, 1.0, 0.0],
     [1.0, 0.0, 0.0, 0.0],
     [0.0, 1.0, 0.0, 0.0],
     [0.0, 0.0, 0.0, 1.0]]
)

DEFAULT_LIGHT_H = 16
DEFAULT_LIGHT_W = 32


def direction_to_uv(d: np.ndarray) -> np.ndarray:
    """Unit directions (..., 3), world frame -> lat-long (u, v) (..., 2) in [0, 1).

    Directions need not be normalized (zero vectors map to the pole u = 0.5, v = 0).
    """
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    r = np.sqrt(x * x + y * y + z * z)
    r = np.where(r > 0, r, 1.0)
    theta = np.arccos(np.clip(z / r, -1.0, 1.0))
    phi = np.arctan2(y, x)
    u = np.mod(0.5 - phi / (2.0 * np.pi), 1.0)
    v = theta / np.pi
    return np.stack([u, v], axis=-1)


def uv_to_direction(uv: np.ndarray) -> np.ndarray:
    """Lat-long (u, v) (..., 2) -> unit world directions (..., 3). Inverse of direction_to_uv."""
    uv = np.asarray(uv, dtype=np.float64)
    phi = 2.0 * np.pi * (0.5 - uv[..., 0])
    theta = np.pi * uv[..., 1]
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


def direction_to_texel(d: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Directions (..., 3) -> integer texel (row, column) of an h x w lat-long grid."""
    uv = direction_to_uv(d)
    col = np.clip(np.floor(uv[..., 0] * w).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(uv[..., 1] * h).astype(np.int64), 0, h - 1)
    return row, col


def texel_directions(h: int = DEFAULT_LIGHT_H, w: int = DEFAULT_LIGHT_W) -> np.ndarray:
    """Unit directions of the texel centres, (h, w, 3), float64, world frame."""
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(j + 0.5) / w, (i + 0.5) / h], axis=-1)
    return uv_to_direction(uv)


def texel_solid_angles(h: int = DEFAULT_LIGHT_H, w: int = DEFAULT_LIGHT_W) -> np.ndarray:
    """Exact solid angle of each texel in steradians, (h, w), float64; sums to 4*pi.

    Row i spans polar angles [pi*i/h, pi*(i+1)/h]: Omega = (2*pi/w) * (cos th0 - cos th1).
    """
    th = np.pi * np.arange(h + 1) / h
    band = (2.0 * np.pi / w) * (np.cos(th[:-1]) - np.cos(th[1:]))
    return np.repeat(band[:, None], w, axis=1)


class LightGrid:
    """An h x w lat-long light grid: directions (h*w, 3) and solid angles (h*w,), row-major
    (texel index k = row * w + col, the order of the ``vis.NNN`` EXR channels)."""

    def __init__(self, h: int = DEFAULT_LIGHT_H, w: int = DEFAULT_LIGHT_W):
        if h < 1 or w < 1:
            raise ValueError(f"light grid must be at least 1x1, got {h}x{w}")
        self.h, self.w = int(h), int(w)
        self.directions = texel_directions(h, w).reshape(-1, 3)
        self.solid_angles = texel_solid_angles(h, w).reshape(-1)

    @property
    def n(self) -> int:
        return self.h * self.w

    @staticmethod
    def parse(spec: str) -> "LightGrid":
        """Parse 'HxW' (e.g. '16x32')."""
        try:
            h, w = (int(s) for s in spec.lower().split("x"))
        except ValueError:
            raise ValueError(f"light grid must be HxW, e.g. 16x32; got {spec!r}") from None
        return LightGrid(h, w)
