"""Hit-point rendering for validation: sphere tracing camera rays into a surface field.

March ``t <- t + step_scale * f(o + t d)`` from the bounding sphere; a ray hits when
``|f| < eps`` before leaving the sphere or using ``max_steps``. At hits the normal is the
normalized SDF gradient and the color the radiance field viewed along the ray.
"""

from __future__ import annotations

import torch

from ltcli.fields.base import SurfaceField
from ltcli.neus.sampling import near_far_sphere


def sphere_trace(field: SurfaceField, origins: torch.Tensor, dirs: torch.Tensor, *, radius: float = 1.0,
                 max_steps: int = 128, eps: float = 1e-4, step_scale: float = 0.9
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, 3), (R, 3) unit -> (hit (R,) bool, t (R,) depth along the ray; inf where missed).

    ``step_scale`` < 1 guards fields whose gradient norm exceeds 1 (not exact distances)."""
    near, far = near_far_sphere(origins, dirs, radius)
    t = near.clone()
    active = torch.ones_like(t, dtype=torch.bool)
    hit = torch.zeros_like(active)
    with torch.no_grad():
        for _ in range(max_steps):
            idx = active.nonzero().squeeze(-1)
            if idx.numel() == 0:
                break
            f = field.sdf(origins[idx] + dirs[idx] * t[idx, None])
            done = f.abs() < eps
            hit[idx[done]] = True
            t[idx] = t[idx] + step_scale * f * (~done)
            gone = t[idx] > far[idx]
            active[idx[done | gone]] = False
    t = torch.where(hit, t, torch.full_like(t, float("inf")))
    return hit, t


def render_hits(field: SurfaceField, origins: torch.Tensor, dirs: torch.Tensor, background: torch.Tensor,
                **trace_kw) -> dict[str, torch.Tensor]:
    """Sphere-traced render: ``hit`` (R,), ``depth`` (R,) (0 where missed), ``normal`` (R, 3) unit
    (0 where missed), ``color`` (R, 3) radiance at the hit (background where missed)."""
    hit, t = sphere_trace(field, origins, dirs, **trace_kw)
    depth = torch.where(hit, t, torch.zeros_like(t))
    normal = torch.zeros_like(origins)
    color = background[None, :].expand_as(origins).clone()
    idx = hit.nonzero().squeeze(-1)
    if idx.numel():
        p = origins[idx] + dirs[idx] * t[idx, None]
        _, g, feat = field.sdf_gradient(p, create_graph=False)
        with torch.no_grad():
            normal[idx] = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            color[idx] = field.radiance(p, g, dirs[idx], feat)
    return {"hit": hit, "depth": depth, "normal": normal, "color": color}
