"""Surface regularizers of the SDF at its zero set: where the images put it (the rays' surface points)
and anywhere in the box (random points projected onto it), and the area of the surface no camera faces."""

from __future__ import annotations

import math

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


NORMAL_L1_EPS = 1e-3    # Charbonnier epsilon of the "l1" normal term (a smooth |d| at d = 0)


def normal_smoothness(field: SurfaceField, points: torch.Tensor, radius: float,
                      generator: torch.Generator | None = None, norm: str = "l2") -> torch.Tensor:
    """Mean squared difference of the unit SDF normals at ``points`` (K, 3) and at the points
    moved by an isotropic Gaussian offset of standard deviation ``radius`` (world units), in
    [0, 4] (UNISURF's surface smoothness term, Oechsle et al. 2021).

    Unlike a smoothness prior on the field's parameters, it penalizes only the curvature of the
    total SDF near the surface, so it does not pull the surface toward whatever the parameters
    are a residual over. For a sphere of radius ``R`` it is ``2 radius^2 / R^2`` to first order
    (the two tangential components of the offset), for a plane 0; 0 when ``points`` is empty.

    ``norm`` "l1": the mean length of the difference instead (``sqrt(d^2 + eps^2) - eps``,
    in [0, 2]), a total variation of the normals. Across a crease the square pays less the wider
    the edge is rounded; the length (``2 sin(angle / 2)``, concave in the angle) pays least for
    a sharp edge, so it smooths noise without pulling creases round (test). On a sphere it is
    ``sqrt(pi / 2) radius / R`` to first order (the mean length of the tangential offset over ``R``)."""
    if points.shape[0] == 0:
        return points.new_zeros(())
    jitter = torch.randn(points.shape, generator=generator, device=points.device, dtype=points.dtype) * radius
    _, g, _ = field.sdf_gradient(torch.cat([points, points + jitter]), create_graph=True)
    n = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    a, b = n.chunk(2)
    d2 = (a - b).square().sum(-1)
    if norm == "l1":
        return ((d2 + NORMAL_L1_EPS ** 2).sqrt() - NORMAL_L1_EPS).mean()
    return d2.mean()


MAX_CENTRES = 1024      # camera centres the facing test compares with (evenly spaced beyond that)


def camera_centres(origins: torch.Tensor, limit: int = MAX_CENTRES) -> torch.Tensor:
    """(C, 3) the distinct ray origins of ``origins`` (M, 3): one per pinhole camera. Beyond
    ``limit`` of them (rays that do not share origins) an evenly spaced subset of ``limit``."""
    centres = torch.unique(origins, dim=0)
    if centres.shape[0] > limit:
        centres = centres[torch.linspace(0, centres.shape[0] - 1, limit, device=centres.device).long()]
    return centres


def facing_no_camera(x: torch.Tensor, grad: torch.Tensor, centres: torch.Tensor, grazing_deg: float = 0.0
                     ) -> torch.Tensor:
    """(N,) bool: the surface through each point ``x`` (N, 3) with SDF gradient ``grad`` (N, 3)
    turns its outward side away from every camera centre in ``centres`` (C, 3), all in the world
    frame, or shows it to them at no more than ``grazing_deg`` above its tangent plane:
    ``cos(n, c - x) <= sin(grazing)`` for all c. No image shows where such surface lies
    (occlusion aside: a surface facing a camera may still be hidden from it), e.g. the underside
    of an object that cameras on the upper hemisphere look down on. A grazing view shows it only
    as a silhouette, whose rim the mask loss already pins."""
    n = torch.nn.functional.normalize(grad.detach(), dim=-1, eps=1e-12)
    to_cam = centres[None] - x.detach()[:, None]                                   # (N, C, 3)
    cos = (to_cam * n[:, None]).sum(-1) / to_cam.norm(dim=-1).clamp_min(1e-12)
    return cos.amax(1) <= math.sin(math.radians(grazing_deg))


def hidden_area(x: torch.Tensor, sdf: torch.Tensor, grad: torch.Tensor, centres: torch.Tensor, width: float,
                volume: float, grazing_deg: float = 0.0, inner_width: float = 0.0) -> torch.Tensor:
    """Monte-Carlo estimate (world units^2) of the area of the zero level set where it faces no
    camera (:func:`facing_no_camera` with ``grazing_deg``), from points ``x`` (N, 3) uniform in a
    box of ``volume`` (world units^3) with their SDF values ``sdf`` (N,) and gradients ``grad`` (N, 3).

    By the coarea formula ``volume * mean(k(sdf) |grad|)`` is the area of the level sets averaged
    over the offsets with a Gaussian ``k`` of standard deviation ``width``; for a plane it does not
    depend on how steep the field is. Its gradient moves the surface by mean-curvature flow, toward
    the least-area surface that spans what the cameras pin: where the images are silent (below an
    object, on the far side of a thin plate) it flattens what the visual hull leaves bulging.

    Inside a part thinner than a few ``width`` the offset level sets end at its medial surface,
    so the average counts less area the thinner the part: a slab of thickness ``T`` scores its
    area times ``Phi(T / (2 width))``, and descent thins it. ``inner_width`` > 0 narrows the
    kernel's inside half to that standard deviation (a continuous two-piece Gaussian, the same
    peak from both sides, unit integral), which removes the bias for parts thicker than a few
    ``inner_width`` while the outside half keeps ``width``'s samples."""
    inner = inner_width if inner_width > 0 else width
    f_all = sdf.detach()
    band = torch.nonzero((f_all < 4.0 * width) & (f_all > -4.0 * inner)).squeeze(1)   # the kernel is ~0 beyond
    hidden = band[facing_no_camera(x[band], grad[band], centres, grazing_deg)]
    f, g = sdf[hidden], grad[hidden]
    side = torch.where(f.detach() >= 0, width, inner)
    k = torch.exp(-0.5 * (f / side).square()) / ((width + inner) * math.sqrt(0.5 * math.pi))
    return volume * (k * g.norm(dim=-1)).sum() / max(x.shape[0], 1)
