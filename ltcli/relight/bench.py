"""What a finer light grid buys when relighting: render one analytic scene under one probe on
several grids and compare with a fine reference grid (``ltrace bench relight``).

Scene (normalized frame, +Z up): a sphere (radius 0.25, centre z = 0.35) over a floor slab
(1.4 x 1.4 x 0.1, top at z = 0), matte albedo 0.5, one camera. Camera hits on the analytic SDF;
shadow rays by L-Tracing (20 steps) on its 128^3 grid (the Numba path the relight stage uses
with a mesh artifact). Each grid's render is compared with the reference grid's on the hit
pixels: PSNR after one common exposure (foreground mean of the reference -> 0.18, so a probe's
sun does not clip everything) and the mean relative error. Times are wall seconds of shadow
rays + shading for the view (camera hits excluded: they do not depend on the grid).
"""

from __future__ import annotations

import time

import numpy as np

from ltcli.cameras import Camera
from ltcli.lights import LightGrid
from ltcli.metrics.image import psnr
from ltcli.relight.probe import prepare_light
from ltcli.relight.views import constant_material, ltrace_visibility, render_view, view_hits
from ltcli.sdf.analytic import Box, Sphere, Union
from ltcli.tracing.params import LTraceParams


def _camera(res: int) -> Camera:
    eye = np.array([1.6, 0.6, 1.2])
    f = -eye / np.linalg.norm(eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = r, np.cross(f, r), f, eye
    foc = 0.5 * res / np.tan(np.radians(22.5))
    return Camera(width=res, height=res, fx=foc, fy=foc, cx=res / 2, cy=res / 2, c2w=c2w)


def light_grid_study(probe: np.ndarray, grids: list[tuple[int, int]], reference: tuple[int, int] = (64, 128),
                     res: int = 64) -> list[dict]:
    """One row per grid (and the reference last): grid, texels, shadow_rays, seconds, psnr, rel_err.

    ``probe``: a lat-long (H, W, 3) linear image (validated and resampled by area to each grid)."""
    sdf = Union(Box(center=(0.0, 0.0, -0.05), half=(0.7, 0.7, 0.05)), Sphere(center=(0.0, 0.0, 0.35), radius=0.25))
    shadow = ltrace_visibility(sdf.to_grid(128), LTraceParams())
    hits = view_hits(sdf, _camera(res))
    material = constant_material([0.5, 0.5, 0.5])
    bg = np.zeros(3, np.float32)
    warm = LightGrid(2, 4)                                    # compile the Numba kernel outside the timings
    shadow(hits.points[:8], hits.normals[:8], warm.directions.astype(np.float32))
    renders = []
    for h, w in list(grids) + [reference]:
        grid = LightGrid(h, w)
        light, _ = prepare_light(probe, grid)
        t0 = time.perf_counter()
        img = render_view(hits, material, [light], grid, shadow, bg).images[0]
        renders.append((grid, time.perf_counter() - t0, img))
    ref = renders[-1][2]
    fg = hits.mask
    k = 0.18 / float(ref[fg].mean())
    rows = []
    for grid, secs, img in renders:
        front = int(((hits.normals @ grid.directions.T) > 0).sum())
        rel = np.abs(img[fg] - ref[fg]).sum() / max(float(ref[fg].sum()), 1e-12)
        rows.append({"grid": f"{grid.h}x{grid.w}", "texels": grid.n, "shadow_rays": front, "seconds": secs,
                     "psnr": psnr(img * k, ref * k, fg), "rel_err": float(rel)})
    return rows
