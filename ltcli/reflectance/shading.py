"""The shading integral over a lat-long light grid (direct light only).

    radiance(x, wo) = sum_k  L_k * V(x, w_k) * f(x, w_k, wo) * max(0, n . w_k) * dOmega_k

with ``w_k`` / ``dOmega_k`` the texel-centre directions / exact solid angles of
:class:`ltcli.lights.LightGrid` (world frame, +Z up), L linear RGB radiance (W sr^-1 m^-2 up to
a global scale), V in [0, 1], f in 1/sr. Only *contributing* pairs (front-lit, V > 0) are
evaluated: :func:`contributing_pairs` lists them, the BRDF is evaluated on those M pairs only,
and :func:`shade` sums them back per point.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ltcli.lights import LightGrid


@dataclass
class Pairs:
    """M contributing (point, texel) pairs. point/texel: (M,) int64; weight: (M,) = V cos dOmega (sr)."""

    point: torch.Tensor
    texel: torch.Tensor
    weight: torch.Tensor
    n_points: int


def grid_tensors(grid: LightGrid, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Texel directions (L, 3) and solid angles (L,) of ``grid`` as tensors (row-major texels)."""
    return (torch.as_tensor(grid.directions, dtype=dtype, device=device),
            torch.as_tensor(grid.solid_angles, dtype=dtype, device=device))


def contributing_pairs(normals: torch.Tensor, vis: torch.Tensor | None, grid: LightGrid) -> Pairs:
    """Front-lit, visible pairs for unit ``normals`` (N, 3) and visibility ``vis`` (N, L) in [0, 1]
    (None: all visible, e.g. a convex object). L must equal grid.n."""
    dirs, dw = grid_tensors(grid, normals.device, normals.dtype)
    cos = normals @ dirs.T                                     # (N, L)
    w = cos.clamp_min(0.0) * dw
    if vis is not None:
        if vis.shape != cos.shape:
            raise ValueError(f"visibility {tuple(vis.shape)} does not match (points, texels) {tuple(cos.shape)}")
        w = w * vis.to(w.dtype)
    point, texel = torch.nonzero(w > 0, as_tuple=True)
    return Pairs(point, texel, w[point, texel], normals.shape[0])


def shade(light: torch.Tensor, pairs: Pairs, brdf: torch.Tensor) -> torch.Tensor:
    """Radiance (N, 3) from light (L, 3) and BRDF values (M, 1 | 3) at the pairs (1/sr)."""
    contrib = light[pairs.texel] * brdf * pairs.weight[:, None]      # (M, 3)
    out = torch.zeros(pairs.n_points, 3, dtype=contrib.dtype, device=contrib.device)
    return out.index_add(0, pairs.point, contrib)
