"""Hit-point rendering for validation: camera rays sphere-traced into a surface field.

The tracing itself is ``ltcli.tracing.camera.trace_surface`` (sphere tracing + secant refinement)
on the field seen as an SDF; at the hits the normal is the normalized SDF gradient and the color
the radiance field viewed along the ray.
"""

from __future__ import annotations

import torch

from ltcli.fields.base import SurfaceField
from ltcli.sdf.neural import NeuralSDF
from ltcli.tracing.camera import trace_surface


def render_hits(field: SurfaceField, origins: torch.Tensor, dirs: torch.Tensor, background: torch.Tensor, *,
                radius: float = 1.0, max_steps: int = 128, eps: float = 1e-4) -> dict[str, torch.Tensor]:
    """Sphere-traced render of R rays (origins (R, 3), unit dirs (R, 3), world frame):
    ``hit`` (R,) bool, ``depth`` (R,) along the ray (0 where missed), ``normal`` (R, 3) unit
    (0 where missed), ``color`` (R, 3) linear radiance at the hit (background where missed)."""
    sdf = NeuralSDF(field)
    hit, t, pts, nrm = trace_surface(sdf, origins.cpu().numpy(), dirs.cpu().numpy(), sphere_radius=radius,
                                     iters=max_steps, eps=eps)
    hit_t = torch.from_numpy(hit).to(origins.device)
    depth = torch.where(hit_t, torch.from_numpy(t).to(origins.device), torch.zeros_like(origins[:, 0]))
    normal = torch.from_numpy(nrm).to(origins.device)
    color = background[None, :].expand_as(origins).clone()
    if bool(hit_t.any()):
        color[hit_t] = sdf.radiance(torch.from_numpy(pts[hit]).to(origins.device), dirs[hit_t]).to(color.dtype)
    return {"hit": hit_t, "depth": depth, "normal": normal, "color": color}
