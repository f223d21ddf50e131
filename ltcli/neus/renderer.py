"""NeuS volume rendering: hierarchical up-sampling and the logistic-CDF opacity.

For a section [z_i, z_{i+1}] the discrete opacity is
``alpha_i = max((Phi_s(f(p_i)) - Phi_s(f(p_{i+1}))) / Phi_s(f(p_i)), 0)`` with ``Phi_s`` the
logistic CDF of sharpness ``s`` (Wang et al. 2021, eq. 13); the SDF at the section ends is
estimated from its mid-point value and the SDF's slope along the ray. Optionally only the
sections near the zero level (by the up-sampling passes' SDF) get the pass with gradients: the
others hold a negligible tail of the logistic density. Radiance is composited
over the dataset background: ``C = sum w_i c_i + (1 - sum w_i) * background`` (or, with deferred
shading, ``C = W c + (1 - W) * background``, ``c`` decoded once from the weighted mean of the
samples' decoder inputs, ``W = sum w_i``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ltcli.fields.base import SurfaceField
from ltcli.neus.occupancy import OccupancyGrid
from ltcli.neus.sampling import near_far_box, near_far_sphere, sample_pdf, stratified_depths


@dataclass
class RenderConfig:
    """Samples per ray: ``n_samples`` uniform + ``n_importance`` in ``up_sample_steps`` rounds
    (hierarchical NeuS sampler), or, when the model has an occupancy grid, ``march_samples``
    uniform steps over the box diagonal kept only in occupied cells and, with
    ``min_transmittance`` > 0, only where a no-gradient pass finds light still arriving."""

    n_samples: int = 64
    n_importance: int = 64
    up_sample_steps: int = 4
    bound_radius: float = 1.0
    base_inv_s: float = 64.0          # up-sampling sharpness of round i: base_inv_s * 2**i (NeuS)
    occupancy_res: int = 0            # > 0: occupancy grid of this many cells per axis, marching sampler
    march_samples: int = 512          # occupancy marching: step = box diagonal / march_samples
    min_transmittance: float = 1e-3   # occupancy marching: samples behind this transmittance are skipped
    sample_in_box: bool = False       # hierarchical sampler: spread the samples over the ray's part inside
                                      # the field's surface box (when it has one), not the whole sphere chord
    min_shade_weight: float = 0.0     # > 0: radiance only at samples of larger compositing weight (the
                                      # others show the background: a color error below their weight)
    grad_band: float = 0.0            # > 0, hierarchical sampler: the gradient pass evaluates only the sections
                                      # within grad_band / s of the zero level by the up-sampling's SDF
                                      # (band_sections); 0: every sample
    grad_band_eikonal: float = 0.25   # ... and, in training, this random share of the other samples, for the
                                      # eikonal term only (each counting 1 / share: the same mean in expectation)
    deferred_shading: bool = False    # decode radiance once per ray, from the weighted mean of the shaded
                                      # samples' decoder inputs (:func:`shade_deferred`), not at every sample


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


def _neus_alpha(sdf: torch.Tensor, grad: torch.Tensor, dirs: torch.Tensor, dists: torch.Tensor,
                inv_s: torch.Tensor, cos_anneal_ratio: float) -> torch.Tensor:
    """Opacity (N,) of sections of length ``dists`` (N,) centred at samples with SDF (N,),
    gradient (N, 3), ray directions (N, 3); with NeuS' cosine annealing, from a "half-cos"
    (rays pass through the surface) at ratio 0 to the true slope at ratio 1."""
    true_cos = (dirs * grad).sum(-1)
    iter_cos = -(torch.relu(-true_cos * 0.5 + 0.5) * (1.0 - cos_anneal_ratio) + torch.relu(-true_cos) * cos_anneal_ratio)
    half = iter_cos * dists * 0.5
    return _section_alpha(sdf - half, sdf + half, inv_s)


def _eikonal(grad: torch.Tensor, relax: torch.Tensor) -> torch.Tensor:
    """Mean (|grad| - 1)^2 over the samples where ``relax`` (N,) is 1."""
    return ((grad.norm(dim=-1) - 1.0).square() * relax).sum() / (relax.sum() + 1e-5)


def shade(field: SurfaceField, x: torch.Tensor, grad: torch.Tensor, dirs: torch.Tensor, feat: torch.Tensor,
          weights: torch.Tensor, background: torch.Tensor, min_weight: float) -> torch.Tensor:
    """Radiance (N, 3) of N samples (points, SDF gradients, unit ray directions, features) with
    compositing weights (N,): evaluated by the field where the weight exceeds ``min_weight``
    (everywhere when it is 0), the background color elsewhere, so a skipped sample changes its
    pixel by less than its weight (and passes no gradient to its opacity)."""
    if min_weight <= 0.0:
        return field.radiance(x, grad, dirs, feat)
    keep = (weights.detach() > min_weight).nonzero()[:, 0]
    rgb = background.to(grad.dtype)[None, :].expand(x.shape[0], 3)
    return rgb.index_copy(0, keep, field.radiance(x[keep], grad[keep], dirs[keep], feat[keep]))


def shade_deferred(field: SurfaceField, x: torch.Tensor, grad: torch.Tensor, ray_dirs: torch.Tensor,
                   feat: torch.Tensor, weights: torch.Tensor, ray: torch.Tensor, background: torch.Tensor,
                   min_weight: float) -> torch.Tensor:
    """Deferred shading: composited color (R, 3) of R rays from N samples (points, SDF gradients,
    features; compositing weights (N,); ``ray`` (N,) the index of each sample's ray).

    The samples whose weight exceeds ``min_weight`` (all when it is 0) give their decoder inputs
    (:meth:`SurfaceField.shading_inputs`), averaged per ray with their weights (total ``W``); the
    field decodes that mean once along the ray direction ``ray_dirs`` (R, 3) to ``c``, and the pixel
    is ``W c + (1 - W) background``. Where one surface holds the weight (a sharp SDF) this equals
    per-sample compositing with the decoder at the surface, at one decoder call per ray instead of
    one per shaded sample."""
    n_r = ray_dirs.shape[0]
    keep = (weights.detach() > min_weight).nonzero()[:, 0] if min_weight > 0.0 else None
    if keep is not None:
        x, grad, feat, weights, ray = x[keep], grad[keep], feat[keep], weights[keep], ray[keep]
    h = field.shading_inputs(x, grad, feat)
    w_sum = weights.new_zeros(n_r).index_add(0, ray, weights)
    h_ray = h.new_zeros(n_r, h.shape[1]).index_add(0, ray, weights[:, None] * h) / w_sum.clamp_min(1e-8)[:, None]
    lit = (w_sum.detach() > 0).nonzero()[:, 0]
    rgb = background.to(h.dtype)[None, :].expand(n_r, 3).index_copy(
        0, lit, field.decode_radiance(h_ray[lit], ray_dirs[lit]))
    return w_sum[:, None] * rgb + (1.0 - w_sum)[:, None] * background[None, :]


def band_sections(sdf: torch.Tensor, band: float) -> torch.Tensor:
    """(R, S) bool: the sections ``[z_i, z_{i+1}]`` whose end SDF values (``sdf`` (R, S) at the
    depths ``z_i``, the last section's far end taken as its near one) straddle the zero level or
    come within ``band`` (world units) of it. The others hold opacity below the logistic
    density's tail at ``band`` (``band = k / s``: about ``4 exp(-k)`` of its peak)."""
    end = torch.cat([sdf[:, 1:], sdf[:, -1:]], -1)
    return (torch.minimum(sdf.abs(), end.abs()) < band) | ((sdf > 0) != (end > 0))


def _composite(field: SurfaceField, inv_s: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor,
               z: torch.Tensor, dists: torch.Tensor, keep: torch.Tensor, background: torch.Tensor,
               cfg: RenderConfig, *, cos_anneal_ratio: float, create_graph: bool,
               relax_radius: float | None = None, eikonal_only: torch.Tensor | None = None,
               eikonal_only_weight: float = 1.0) -> dict[str, torch.Tensor]:
    """Shade and composite the samples ``keep`` (R, S) bool at depths ``z`` (R, S) (section
    mid-points) with section lengths ``dists`` (R, S) of R rays (origins, unit dirs (R, 3), world
    frame); the other samples have no opacity. The outputs of :func:`render_rays`, the eikonal
    term over the kept samples within ``relax_radius`` of the origin (all when None) and the
    samples ``eikonal_only`` (R, S) bool (disjoint from ``keep``), which count
    ``eikonal_only_weight`` times each in its mean and nowhere else."""
    n_r = origins.shape[0]
    ri, si = keep.nonzero(as_tuple=True)
    d, zs = dirs[ri], z[ri, si]
    x = origins[ri] + d * zs[:, None]
    n_keep = x.shape[0]
    if eikonal_only is not None:
        ei, es = eikonal_only.nonzero(as_tuple=True)
        x_all = torch.cat([x, origins[ei] + dirs[ei] * z[ei, es][:, None]])
    else:
        x_all = x
    sdf, grad_all, feat = field.sdf_gradient(x_all, create_graph=create_graph)
    sdf, grad, feat = sdf[:n_keep], grad_all[:n_keep], feat[:n_keep]
    a = _neus_alpha(sdf, grad, d, dists[ri, si], inv_s, cos_anneal_ratio)
    w = alpha_to_weights(torch.zeros(z.shape, dtype=a.dtype, device=z.device).index_put((ri, si), a))[ri, si]
    zeros = torch.zeros(n_r, dtype=a.dtype, device=z.device)
    weight_sum = zeros.index_add(0, ri, w)
    unit_n = grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    if cfg.deferred_shading:
        color = shade_deferred(field, x, grad, dirs, feat, w, ri, background, cfg.min_shade_weight)
    else:
        rgb = shade(field, x, grad, d, feat, w, background, cfg.min_shade_weight)
        color = (torch.zeros(n_r, 3, dtype=a.dtype, device=z.device).index_add(0, ri, w[:, None] * rgb)
                 + (1.0 - weight_sum)[:, None] * background[None, :])
    relax = (torch.ones_like(x_all[:, 0]) if relax_radius is None
             else (x_all.norm(dim=-1) < relax_radius).to(grad.dtype))
    if eikonal_only is not None:
        relax[n_keep:] *= eikonal_only_weight
    return {
        "color": color,
        "weight_sum": weight_sum,
        "depth": zeros.index_add(0, ri, w * zs),
        "normal": torch.zeros(n_r, 3, dtype=a.dtype, device=z.device).index_add(0, ri, w[:, None] * unit_n),
        "eikonal": _eikonal(grad_all, relax),
    }


def render_rays(field: SurfaceField, inv_s: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor,
                background: torch.Tensor, cfg: RenderConfig, *, cos_anneal_ratio: float = 1.0,
                perturb: bool = False, generator: torch.Generator | None = None,
                create_graph: bool = False, occupancy: OccupancyGrid | None = None) -> dict[str, torch.Tensor]:
    """Render R rays (origins (R, 3), unit dirs (R, 3), world frame).

    Returns ``color`` (R, 3) linear, ``weight_sum`` (R,) opacity, ``depth`` (R,) expected depth
    along the ray, ``normal`` (R, 3) weighted unit normal, ``eikonal`` () mean (|grad f| - 1)^2
    over the shaded samples (hierarchical sampler: those inside 1.2 x the bounding sphere).
    With ``cfg.grad_band`` > 0 the hierarchical sampler shades only the sections within
    ``grad_band / s`` of the zero level (:func:`band_sections`), and with ``create_graph`` its
    eikonal mean also takes a random share ``cfg.grad_band_eikonal`` of the other samples (drawn
    from ``generator``), each weighted by the inverse share. With ``occupancy`` the samples are
    marched through its occupied cells (:func:`render_rays_marched`), otherwise NeuS'
    hierarchical sampler is used."""
    if occupancy is not None:
        return render_rays_marched(field, inv_s, origins, dirs, background, cfg, occupancy,
                                   cos_anneal_ratio=cos_anneal_ratio, perturb=perturb, generator=generator,
                                   create_graph=create_graph)
    near, far = near_far_sphere(origins, dirs, cfg.bound_radius)
    box = field.surface_box() if cfg.sample_in_box else None
    if box is not None:
        near_b, far_b = near_far_box(origins, dirs, box[0], box[1])
        near = torch.maximum(near, near_b)
        far = torch.maximum(torch.minimum(far, far_b), near + 1e-4)
    n_r = origins.shape[0]
    z = stratified_depths(near, far, cfg.n_samples, perturb=perturb, generator=generator)
    sdf = None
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
    dists = torch.cat([z[:, 1:] - z[:, :-1], ((far - near) / cfg.n_samples)[:, None]], -1)
    extra, extra_weight = None, 1.0
    if cfg.grad_band > 0 and sdf is not None:
        keep = band_sections(sdf, cfg.grad_band / float(inv_s.detach()))
        if create_graph and cfg.grad_band_eikonal > 0:
            # a random share of the other samples keeps the eikonal mean of all of them (unbiased)
            draw = torch.rand(z.shape, generator=generator, device=z.device)
            extra, extra_weight = ~keep & (draw < cfg.grad_band_eikonal), 1.0 / cfg.grad_band_eikonal
    else:
        keep = torch.ones(z.shape, dtype=torch.bool, device=z.device)
    return _composite(field, inv_s, origins, dirs, z + 0.5 * dists, dists, keep, background, cfg,
                      cos_anneal_ratio=cos_anneal_ratio, create_graph=create_graph,
                      relax_radius=1.2 * cfg.bound_radius, eikonal_only=extra, eikonal_only_weight=extra_weight)


def render_rays_marched(field: SurfaceField, inv_s: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor,
                        background: torch.Tensor, cfg: RenderConfig, occupancy: OccupancyGrid, *,
                        cos_anneal_ratio: float = 1.0, perturb: bool = False,
                        generator: torch.Generator | None = None, create_graph: bool = False
                        ) -> dict[str, torch.Tensor]:
    """Render R rays by uniform marching through the occupied cells of ``occupancy``.

    Steps of ``dt = box diagonal / cfg.march_samples`` from the ray's entry into the box (one
    random offset per ray with ``perturb``, mid-steps otherwise); the field is evaluated only at
    samples in occupied cells, and, with ``cfg.min_transmittance`` > 0, only at those a first
    no-gradient pass finds light reaching (transmittance above it). Rays with no sample show
    the background. Same outputs as :func:`render_rays` (``eikonal`` over the shaded samples)."""
    n_r = origins.shape[0]
    lo, hi = occupancy.aabb[0], occupancy.aabb[1]
    dt = float((hi - lo).norm()) / cfg.march_samples
    near, far = near_far_box(origins, dirs, lo, hi)
    span = (far - near).clamp_min(0.0)
    n_max = max(1, int(torch.ceil(span.max() / dt)) if n_r else 1)
    offset = (torch.rand(n_r, 1, generator=generator, device=origins.device) if perturb
              else torch.full((n_r, 1), 0.5, device=origins.device))
    z = near[:, None] + (torch.arange(n_max, device=origins.device)[None, :] + offset) * dt      # (R, S)
    pts = origins[:, None, :] + dirs[:, None, :] * z[..., None]
    keep = (z < far[:, None]) & occupancy.lookup(pts)
    if cfg.min_transmittance > 0 and bool(keep.any()):
        with torch.no_grad():
            ri, si = keep.nonzero(as_tuple=True)
            sdf, grad, _ = field.sdf_gradient(pts[ri, si], create_graph=False)
            a = _neus_alpha(sdf, grad, dirs[ri], torch.full_like(sdf, dt), inv_s.detach(), cos_anneal_ratio)
            alpha = torch.zeros(z.shape, device=z.device).index_put((ri, si), a)
            trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-7], -1), -1)[:, :-1]
            keep = keep & (trans > cfg.min_transmittance)                    # light still reaching the sample
    return _composite(field, inv_s, origins, dirs, z, torch.full_like(z, dt), keep, background, cfg,
                      cos_anneal_ratio=cos_anneal_ratio, create_graph=create_graph)
