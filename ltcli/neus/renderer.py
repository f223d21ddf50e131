"""NeuS volume rendering: hierarchical up-sampling and the logistic-CDF opacity.

For a section [z_i, z_{i+1}] the discrete opacity is
``alpha_i = max((Phi_s(f(p_i)) - Phi_s(f(p_{i+1}))) / Phi_s(f(p_i)), 0)`` with ``Phi_s`` the
logistic CDF of sharpness ``s`` (Wang et al. 2021, eq. 13); the SDF at the section ends is
estimated from its mid-point value and the SDF's slope along the ray. Radiance is composited
over the dataset background: ``C = sum w_i c_i + (1 - sum w_i) * background``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ltcli.fields.base import SurfaceField
from ltcli.neus.sampling import near_far_sphere, sample_pdf, stratified_depths


@dataclass
class RenderConfig:
    """Samples per ray: ``n_samples`` uniform + ``n_importance`` in ``up_sample_steps`` rounds."""

    n_samples: int = 64
    n_importance: int = 64
    up_sample_steps: int = 4
    bound_radius: float = 1.0
    base_inv_s: float = 64.0          # up-sampling sharpness of round i: base_inv_s * 2**i (NeuS)


def _section_alpha(prev_sdf: torch.Tensor, next_sdf: torch.Tensor, inv_s: torch.Tensor | float) -> torch.Tensor:
    prev_cdf = torch.sigmoid(prev_sdf * inv_s)
    next_cdf = torch.sigmoid(next_sdf * inv_s)
    return ((prev_cdf - next_cdf + 1e-5) / (prev_cdf + 1e-5)).clamp(0.0, 1.0)


def alpha_to_weights(alpha: torch.Tensor) -> torch.Tensor:
    """(R, S) opacities -> (R, S) weights ``alpha_i * prod_{j<i} (1 - alpha_j)``."""
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-7], -1), -1)[:, :-1]
    return alpha * trans


def up_sample(origins: torch.Tensor, dirs: torch.Tensor, z: torch.Tensor, sdf: torch.Tensor, n: int,
              inv_s: float, radius: float) -> torch.Tensor:
    """NeuS importance sampling from a fixed sharpness: (R, S) depths + SDF -> (R, n) new depths.

    The slope of each section is the smaller of its own and its predecessor's (robust near
    the surface), clipped to [-1e3, 0] (only approaching the surface from outside counts), and
    zero for sections outside the bounding sphere."""
    pts = origins[:, None, :] + dirs[:, None, :] * z[..., None]
    r = pts.norm(dim=-1)
    inside = (r[:, :-1] < radius) | (r[:, 1:] < radius)
    prev_sdf, next_sdf = sdf[:, :-1], sdf[:, 1:]
    dist = z[:, 1:] - z[:, :-1]
    mid_sdf = 0.5 * (prev_sdf + next_sdf)
    cos = (next_sdf - prev_sdf) / (dist + 1e-5)
    prev_cos = torch.cat([torch.zeros_like(cos[:, :1]), cos[:, :-1]], -1)
    cos = torch.minimum(prev_cos, cos).clamp(-1e3, 0.0) * inside
    alpha = _section_alpha(mid_sdf - cos * dist * 0.5, mid_sdf + cos * dist * 0.5, inv_s)
    return sample_pdf(z, alpha_to_weights(alpha), n).detach()


def merge_depths(z: torch.Tensor, sdf: torch.Tensor, z_new: torch.Tensor, sdf_new: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge sorted depths (R, S) with new ones (R, n) and carry their SDF values along."""
    z_all = torch.cat([z, z_new], -1)
    z_all, order = torch.sort(z_all, -1)
    sdf_all = torch.cat([sdf, sdf_new], -1).gather(1, order)
    return z_all, sdf_all


def render_rays(field: SurfaceField, inv_s: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor,
                background: torch.Tensor, cfg: RenderConfig, *, cos_anneal_ratio: float = 1.0,
                perturb: bool = False, generator: torch.Generator | None = None,
                create_graph: bool = False) -> dict[str, torch.Tensor]:
    """Render R rays (origins (R, 3), unit dirs (R, 3), world frame).

    Returns ``color`` (R, 3) linear, ``weight_sum`` (R,) opacity, ``depth`` (R,) expected depth
    along the ray, ``normal`` (R, 3) weighted unit normal, ``eikonal`` () mean (|grad f| - 1)^2
    over samples inside 1.2 x the bounding sphere, ``weights`` (R, S), ``z`` (R, S)."""
    near, far = near_far_sphere(origins, dirs, cfg.bound_radius)
    n_r = origins.shape[0]
    z = stratified_depths(near, far, cfg.n_samples, perturb=perturb, generator=generator)
    if cfg.n_importance > 0 and cfg.up_sample_steps > 0:
        with torch.no_grad():
            pts = origins[:, None, :] + dirs[:, None, :] * z[..., None]
            sdf = field.sdf(pts.reshape(-1, 3)).reshape(n_r, -1)
            per_step = cfg.n_importance // cfg.up_sample_steps
            for i in range(cfg.up_sample_steps):
                z_new = up_sample(origins, dirs, z, sdf, per_step, cfg.base_inv_s * 2 ** i, cfg.bound_radius)
                pts_new = origins[:, None, :] + dirs[:, None, :] * z_new[..., None]
                sdf_new = field.sdf(pts_new.reshape(-1, 3)).reshape(n_r, -1)
                z, sdf = merge_depths(z, sdf, z_new, sdf_new)
    sample_dist = 2.0 * cfg.bound_radius / cfg.n_samples
    dists = torch.cat([z[:, 1:] - z[:, :-1], torch.full_like(z[:, :1], sample_dist)], -1)
    mid_z = z + 0.5 * dists
    pts = origins[:, None, :] + dirs[:, None, :] * mid_z[..., None]
    n_s = pts.shape[1]
    flat = pts.reshape(-1, 3)
    dirs_s = dirs[:, None, :].expand(-1, n_s, -1).reshape(-1, 3)
    sdf, grad, feat = field.sdf_gradient(flat, create_graph=create_graph)
    rgb = field.radiance(flat, grad, dirs_s, feat).reshape(n_r, n_s, 3)
    true_cos = (dirs_s * grad).sum(-1)
    # cosine annealing (NeuS): from a "half-cos" (allows rays through the surface) to true_cos
    iter_cos = -(torch.relu(-true_cos * 0.5 + 0.5) * (1.0 - cos_anneal_ratio) + torch.relu(-true_cos) * cos_anneal_ratio)
    half = iter_cos * dists.reshape(-1) * 0.5
    alpha = _section_alpha(sdf - half, sdf + half, inv_s).reshape(n_r, n_s)
    weights = alpha_to_weights(alpha)
    weight_sum = weights.sum(-1)
    color = (weights[..., None] * rgb).sum(1) + (1.0 - weight_sum)[:, None] * background[None, :]
    grad_norm = grad.norm(dim=-1).reshape(n_r, n_s)
    relax = (pts.norm(dim=-1) < 1.2 * cfg.bound_radius).to(grad_norm.dtype)
    eikonal = ((grad_norm - 1.0).square() * relax).sum() / (relax.sum() + 1e-5)
    unit_n = (grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-9)).reshape(n_r, n_s, 3)
    return {
        "color": color,
        "weight_sum": weight_sum,
        "depth": (weights * mid_z).sum(-1),
        "normal": (weights[..., None] * unit_n).sum(1),
        "eikonal": eikonal,
        "weights": weights,
        "z": mid_z,
    }
