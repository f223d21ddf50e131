"""Shade surface points under one or more lights, through ``ltcli.reflectance.shading``.

    radiance(x, wo) = sum_k L_k V(x, w_k) (albedo(x) / pi + f_spec(x, w_k, wo)) max(0, n . w_k) dOmega_k

The BRDF depends on the point, the texel and the view but not on the light's values, so it is
evaluated once per contributing (point, texel) pair and reused for every light of one grid
(all probes and OLAT texels of a relight run): the cost of extra probes is one weighted sum each.
Points are processed in chunks so memory stays O(chunk x L).

Frames and units: world frame (+Z up, ``ltcli.lights``); ``normals`` unit outward; ``view_dirs``
unit, from the point toward the camera; albedo linear RGB reflectance in [0, 1]; lights linear
RGB radiance (L, 3); V in [0, 1]; f_spec achromatic, 1/sr; output linear RGB radiance (N, 3).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch

from ltcli.lights import LightGrid
from ltcli.reflectance.shading import contributing_pairs, grid_tensors, shade

#: f_spec at M pairs: (global point index (M,), normal (M,3), light dir wi (M,3), view dir wo (M,3)) -> (M,1) 1/sr
SpecularFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


@torch.no_grad()
def relight_points(normals: torch.Tensor, view_dirs: torch.Tensor, albedo: torch.Tensor,
                   lights: Sequence[torch.Tensor], grid: LightGrid, vis: torch.Tensor | None = None,
                   specular: SpecularFn | None = None, chunk: int = 8192) -> list[torch.Tensor]:
    """Radiance (N, 3) of N points under each light in ``lights`` ((L, 3) each, L = grid.n).

    ``vis``: (N, L) float visibility in [0, 1] (None = all visible). Integer tensors are refused:
    ``SurfaceSamples.vis`` stores 0..255 but L-Tracing's ``VisibilityResult.vis`` 0/1, so the
    caller converts (``SurfaceSamples.visibility()`` / ``.float()``).
    ``specular``: None for a Lambertian surface (see ``SpecularFn``).
    """
    n_pts = normals.shape[0]
    for name, t in (("view_dirs", view_dirs), ("albedo", albedo)):
        if t.shape != (n_pts, 3):
            raise ValueError(f"{name} must be ({n_pts}, 3), got {tuple(t.shape)}")
    stacked = [torch.as_tensor(light, dtype=normals.dtype, device=normals.device) for light in lights]
    for light in stacked:
        if light.shape != (grid.n, 3):
            raise ValueError(f"light of shape {tuple(light.shape)} does not match the {grid.h}x{grid.w} grid")
    if vis is not None and vis.shape != (n_pts, grid.n):
        raise ValueError(f"visibility {tuple(vis.shape)} does not match ({n_pts}, {grid.n})")
    if vis is not None and not vis.is_floating_point():
        raise ValueError(f"visibility must be a float tensor in [0, 1], got {vis.dtype}")
    dirs, _ = grid_tensors(grid, normals.device, normals.dtype)
    outs = [torch.zeros(n_pts, 3, dtype=normals.dtype, device=normals.device) for _ in stacked]
    for s in range(0, n_pts, chunk):
        sl = slice(s, min(s + chunk, n_pts))
        v = None if vis is None else vis[sl].to(normals.device, normals.dtype)
        pairs = contributing_pairs(normals[sl], v, grid)
        brdf = albedo[sl][pairs.point] / math.pi
        if specular is not None and pairs.point.numel():
            brdf = brdf + specular(pairs.point + s, normals[sl][pairs.point], dirs[pairs.texel],
                                   view_dirs[sl][pairs.point])
        for out, light in zip(outs, stacked):
            out[sl] = shade(light, pairs, brdf)
    return outs
