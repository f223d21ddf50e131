"""An oracle scene for factorization tests: five Lambertian spheres resting on a disk, one known
smooth albedo field rho(x) over the scene, a known 16x32 light (sky + sun), exact analytic
visibility (ray-sphere and ray-disk intersection), radiance rendered by the shading
integral. Optionally a uniform GGX coat.

Why several spheres: on one convex sphere rho(x) E(n(x)) is ambiguous (any smooth irradiance
E' with rho' = rho E / E' renders the same image); with several small spheres nearby points
have very different normals, so a *smooth* albedo separates from the irradiance (the
intrinsic-image assumption the smoothness loss encodes) and cast shadows pin the light."""

from __future__ import annotations

import math

import torch

from ltcli.factorize.samples import SurfaceSamples
from ltcli.lights import LightGrid
from ltcli.reflectance import lobes
from ltcli.reflectance.shading import contributing_pairs, grid_tensors, shade

RADIUS, DISK_R = 0.2, 0.9
CENTERS = torch.tensor([[0.0, 0.0, RADIUS], [0.45, 0.1, RADIUS], [-0.35, 0.35, RADIUS],
                        [-0.2, -0.45, RADIUS], [0.25, -0.4, RADIUS]], dtype=torch.float64)


def true_light(grid: LightGrid) -> torch.Tensor:
    d, _ = grid_tensors(grid, dtype=torch.float64)
    sky = (0.25 + 0.6 * d[:, 2].clamp_min(0))[:, None] * torch.tensor([0.6, 0.8, 1.0], dtype=torch.float64)
    sun_dir = torch.tensor([0.55, 0.3, 0.78], dtype=torch.float64)
    sun_dir = sun_dir / sun_dir.norm()
    ang = torch.acos((d @ sun_dir).clamp(-1, 1))
    sun = 6.0 * torch.exp(-(ang / 0.2) ** 2)[:, None] * torch.tensor([1.0, 0.85, 0.6], dtype=torch.float64)
    return (sky + sun).float()


def true_albedo(x: torch.Tensor) -> torch.Tensor:
    """Smooth RGB albedo field in [0.15, 0.7] (float32 (P, 3))."""
    return torch.stack([0.45 + 0.25 * torch.sin(3 * x[:, 0] + 1), 0.4 + 0.2 * torch.cos(2.5 * x[:, 1]),
                        0.35 + 0.2 * torch.sin(2 * (x[:, 0] + x[:, 1]) + 2 * x[:, 2])], -1).float()


def _visibility(p: torch.Tensor, sphere_id: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """(P, L) exact: a point is shadowed by every sphere but its own (convex: its own sphere
    only hides back-facing directions, which the cosine removes) and, on a sphere, by the disk."""
    blocked = torch.zeros(p.shape[0], d.shape[0], dtype=torch.bool)
    for j, c in enumerate(CENTERS):
        pc = (p - c)[:, None, :]
        b = (pc * d[None]).sum(-1)
        cc = (pc * pc).sum(-1) - RADIUS ** 2
        blocked |= (b < 0) & (b * b - cc > 0) & (sphere_id != j)[:, None]
    dz = d[None, :, 2].expand(p.shape[0], -1)
    t = -p[:, None, 2] / torch.where(dz < 0, dz, torch.full_like(dz, -1.0))
    q = p[:, None, :2] + t[..., None] * d[None, :, :2]
    blocked |= (dz < 0) & (t > 1e-6) & (q.norm(dim=-1) < DISK_R) & (sphere_id >= 0)[:, None]
    return (~blocked).double()


def oracle_samples(grid: LightGrid, n_sphere: int = 3000, n_disk: int = 2000, seed: int = 0,
                   ggx: tuple[float, float] | None = None) -> tuple[SurfaceSamples, torch.Tensor]:
    """(samples, true light (L, 3)). ``ggx = (alpha, f0)`` adds a uniform GGX coat (Schlick)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(n_sphere, 3, generator=g, dtype=torch.float64)
    ns = u / u.norm(dim=-1, keepdim=True)
    ns = torch.where(ns[:, 2:3] < -0.8, -ns, ns)           # skip the hidden contact region
    sid = torch.randint(0, len(CENTERS), (n_sphere,), generator=g)
    ps = CENTERS[sid] + RADIUS * ns
    r = DISK_R * torch.sqrt(torch.rand(n_disk, generator=g, dtype=torch.float64))
    a = 2 * math.pi * torch.rand(n_disk, generator=g, dtype=torch.float64)
    pd = torch.stack([r * a.cos(), r * a.sin(), torch.zeros_like(r)], -1)
    pd = pd[torch.cdist(pd, CENTERS).min(1).values > RADIUS + 1e-3]
    nd = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(pd)
    p, n = torch.cat([ps, pd]), torch.cat([ns, nd])
    sphere_id = torch.cat([sid, torch.full((len(pd),), -1, dtype=torch.long)])
    # one of 8 cameras on a ring at elevation 35 deg, distance 3: the first facing the point
    cams = torch.stack([torch.tensor([3 * math.cos(k * math.pi / 4) * math.cos(0.6),
                                      3 * math.sin(k * math.pi / 4) * math.cos(0.6), 3 * math.sin(0.6)])
                        for k in range(8)]).double()
    to_cam = cams[None] - p[:, None]
    to_cam = to_cam / to_cam.norm(dim=-1, keepdim=True)
    facing = (to_cam * n[:, None]).sum(-1)
    view = facing.argmax(1)
    wo = to_cam[torch.arange(len(p)), view]
    d, _ = grid_tensors(grid, dtype=torch.float64)
    vis = _visibility(p, sphere_id, d)
    light = true_light(grid).double()
    pairs = contributing_pairs(n, vis, grid)
    brdf = true_albedo(p.float()).double()[pairs.point] / math.pi
    if ggx is not None:
        brdf = brdf + lobes.ggx(n[pairs.point], d[pairs.texel], wo[pairs.point], ggx[0], ggx[1])[:, None]
    rgb = shade(light, pairs, brdf)
    samples = SurfaceSamples(p.float(), n.float(), wo.float(), rgb.float(), SurfaceSamples.quantize_vis(vis),
                             view, torch.arange(len(p)), [f"cam{k}" for k in range(8)])
    return samples, light.float()
