"""Reading a visibility artifact's per-view maps back for relighting (layout of
``stages/visibility.py``: ``views/<view>/geometry.exr`` with float32 channels P.x P.y P.z N.x N.y
N.z hit, and ``views/<view>/vis.exr`` with half channels ``vis.000`` .. ``vis.{L-1}`` (row-major
lat-long texels, ``ltcli.lights``) and attributes ``ltrace.light_h`` / ``ltrace.light_w``).

When the factors' visibility artifact already holds a view at the size relighting renders it,
its surface points, normals and visibility are used as they are: the same points and shadows
the factors were trained on, and no ray is traced again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltcli.cameras import Camera
from ltcli.io import exr
from ltcli.lights import LightGrid
from ltcli.rays import camera_rays
from ltcli.relight.views import ViewHits


def stored_view(folder: Path, cam: Camera, grid: LightGrid) -> tuple[ViewHits, np.ndarray] | None:
    """(hits, V (P, L) float32) of one view folder when its maps match ``cam``'s size and ``grid``,
    else None (missing files, another size or another light grid)."""
    geo_p, vis_p = folder / "geometry.exr", folder / "vis.exr"
    if not (geo_p.is_file() and vis_p.is_file()):
        return None
    geo, _ = exr.read_exr(geo_p)
    if geo["hit"].shape != (cam.height, cam.width):
        return None
    chans, attrs = exr.read_exr(vis_p)
    if (attrs.get("ltrace.light_h"), attrs.get("ltrace.light_w")) != (grid.h, grid.w):
        return None
    idx = np.flatnonzero(geo["hit"].ravel() > 0.5)
    pts = np.stack([geo[f"P.{a}"].ravel()[idx] for a in "xyz"], -1).astype(np.float32)
    nrm = np.stack([geo[f"N.{a}"].ravel()[idx] for a in "xyz"], -1).astype(np.float32)
    _, d = camera_rays(cam)
    vis = np.stack([chans[c].ravel()[idx] for c in exr.texel_channel_names(grid.n)], -1).astype(np.float32)
    return ViewHits(cam.height, cam.width, idx.astype(np.int64), pts, nrm, -d[idx].astype(np.float32)), vis
