"""Lat-long light probes made by the project, in the ``ltcli.lights`` convention (+Z up, row 0 =
zenith, image centre faces +X). Values are linear RGB radiance (W sr^-1 m^-2, arbitrary scale).
"""

from __future__ import annotations

import numpy as np

from ltcli import lights
from ltcli.io.probes import resample_probe

SUN_ELEVATION = np.radians(40.0)
SUN_AZIMUTH = np.radians(35.0)       # from +X towards +Y
SUN_RADIUS = np.radians(2.0)         # angular radius of the sun disk
SUN_IRRADIANCE = 2.2                 # irradiance from the sun on a surface facing it
OLAT_UPSAMPLE = 8                    # an OLAT texel is rendered as an 8x8 block of a finer map
GRID_UPSAMPLE = 16                   # a grid light (oracle scenes) is rendered as 16x16 blocks


def sun_direction(elevation: float = SUN_ELEVATION, azimuth: float = SUN_AZIMUTH) -> np.ndarray:
    """Unit world direction towards the sun, (3,)."""
    ce = np.cos(elevation)
    return np.array([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)])


def procedural_sky(h: int = 256, w: int = 512, *, sun: np.ndarray | None = None, sun_disk: bool = True
                   ) -> np.ndarray:
    """HDR sky with a sun, (h, w, 3) float32 linear.

    Blue zenith brightening to a pale horizon, a warm glow around the sun, a dim brown ground
    below the horizon (soft edge over ~3 deg) and (``sun_disk``) a sun disk of radius
    ``SUN_RADIUS`` whose radiance makes its irradiance ``SUN_IRRADIANCE``; the sky adds about
    1.0 on an upward plane.
    """
    sun = sun_direction() if sun is None else np.asarray(sun, float) / np.linalg.norm(sun)
    d = lights.texel_directions(h, w)                                    # (h, w, 3)
    z = d[..., 2]
    zenith = np.array([0.10, 0.20, 0.45])
    horizon = np.array([0.45, 0.48, 0.55])
    t = np.exp(-np.clip(z, 0, 1) / 0.25)[..., None]
    sky = (1 - t) * zenith + t * horizon
    cos_sun = np.clip(d @ sun, -1.0, 1.0)
    ang = np.arccos(cos_sun)
    sky = sky + np.array([0.6, 0.45, 0.25]) * np.exp(-ang / 0.2)[..., None]
    ground = np.array([0.12, 0.10, 0.08])
    g = (0.5 + 0.5 * np.tanh(z / 0.03))[..., None]                       # 1 above the horizon
    img = g * sky + (1 - g) * ground
    disk = (ang < SUN_RADIUS) & sun_disk
    omega = lights.texel_solid_angles(h, w)
    sun_solid_angle = float((omega * disk).sum())
    if sun_solid_angle > 0:
        img[disk] += np.array([1.0, 0.93, 0.82]) * SUN_IRRADIANCE / sun_solid_angle
    return img.astype(np.float32)


def constant_probe(radiance: float, h: int = 8, w: int = 16) -> np.ndarray:
    """Uniform environment of the given radiance, (h, w, 3) float32."""
    return np.full((h, w, 3), radiance, np.float32)


def olat_probe(row: int, col: int, h: int = lights.DEFAULT_LIGHT_H, w: int = lights.DEFAULT_LIGHT_W,
               *, upsample: int = OLAT_UPSAMPLE) -> tuple[np.ndarray, float]:
    """One-light-at-a-time probe: texel (row, col) of an h x w grid lit, everything else 0.

    Returns the probe at (h*upsample, w*upsample, 3) (nearest-neighbour replicated, so Mitsuba's
    bilinear lookup blurs only the block's outer half-pixel) and the texel radiance, chosen so
    that the texel's irradiance is pi: a white Lambertian surface facing it renders at 1.
    """
    if not (0 <= row < h and 0 <= col < w):
        raise ValueError(f"OLAT texel ({row}, {col}) outside the {h}x{w} grid")
    radiance = np.pi / float(lights.texel_solid_angles(h, w)[row, col])
    grid = np.zeros((h, w, 3), np.float32)
    grid[row, col] = radiance
    return grid_probe(grid, upsample), radiance


def grid_probe(light: np.ndarray, upsample: int = GRID_UPSAMPLE) -> np.ndarray:
    """A light given on a lat-long grid, (h, w, 3), as the piecewise-constant probe
    (h * upsample, w * upsample, 3) float32 that Mitsuba renders: each texel replicated into an
    upsample x upsample block, so Mitsuba's bilinear lookup is the texel's value everywhere but
    in the outer half fine pixel of each block, and the probe's solid-angle area average back
    onto the h x w grid is ``light`` exactly."""
    return np.repeat(np.repeat(np.asarray(light, np.float32), upsample, axis=0), upsample, axis=1)


def oracle_light(h: int = lights.DEFAULT_LIGHT_H, w: int = lights.DEFAULT_LIGHT_W,
                 probe: np.ndarray | None = None) -> np.ndarray:
    """The light of an oracle scene on the h x w grid, (h, w, 3) float32: ``probe`` (default: the
    procedural sky without its sun disk, whose ~2 deg sun would sit in one texel and carry most of
    the irradiance) area-resampled onto the grid (solid-angle weighted, power kept)."""
    src = procedural_sky(sun_disk=False) if probe is None else probe
    return np.asarray(resample_probe(src, h, w), np.float32)
