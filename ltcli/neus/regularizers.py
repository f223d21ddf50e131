"""Surface regularizers of the SDF at its zero set: where the images put it (the rays' surface points)
and anywhere in the box (random points projected onto it)."""

from __future__ import annotations

import torch

from ltcli.fields.base import SurfaceField


def surface_points(origins: torch.Tensor, dirs: torch.Tensor, depth: torch.Tensor, weight_sum: torch.Tensor,
                   min_opacity: float = 0.5) -> torch.Tensor:
    """(K, 3) detached surface points of the rays (origins, unit dirs (R, 3), world frame) whose
    rendered opacity ``weight_sum`` (R,) exceeds ``min_opacity``: origin + dir x the expected depth
    normalized by the opacity (``depth`` (R,) is the weight-summed depth)."""
    keep = weight_sum.detach() > min_opacity
    t = depth.detach()[keep] / weight_sum.detach()[keep]
    return origins[keep] + dirs[keep] * t[:, None]


def projected_points(x: torch.Tensor, sdf: torch.Tensor, grad: torch.Tensor, band: float) -> torch.Tensor:
    """(K, 3) detached projections onto the zero level set of the points ``x`` (N, 3) whose SDF
    values ``sdf`` (N,) lie within ``band`` (world units) of it: one Newton step
    ``x - sdf * grad / |grad|^2`` with the SDF gradients ``grad`` (N, 3): exact for a linear
    field and for an exact signed distance (a sphere), off by second order in ``sdf`` otherwise."""
    keep = sdf.detach().abs() < band
    g = grad.detach()[keep]
    return x.detach()[keep] - (sdf.detach()[keep] / g.square().sum(-1).clamp_min(1e-12))[:, None] * g


def normal_smoothness(field: SurfaceField, points: torch.Tensor, radius: float,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """Mean squared difference of the unit SDF normals at ``points`` (K, 3) and at the points
    moved by an isotropic Gaussian offset of standard deviation ``radius`` (world units), in
    [0, 4] (UNISURF's surface smoothness term, Oechsle et al. 2021).

    Unlike a smoothness prior on the field's parameters, it penalizes only the curvature of the
    total SDF near the surface, so it does not pull the surface toward whatever the parameters
    are a residual over. For a sphere of radius ``R`` it is ``2 radius^2 / R^2`` to first order
    (the two tangential components of the offset), for a plane 0; 0 when ``points`` is empty."""
    if points.shape[0] == 0:
        return points.new_zeros(())
    jitter = torch.randn(points.shape, generator=generator, device=points.device, dtype=points.dtype) * radius
    _, g, _ = field.sdf_gradient(torch.cat([points, points + jitter]), create_graph=True)
    n = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    a, b = n.chunk(2)
    return (a - b).square().sum(-1).mean()
