"""Ray sampling: interval on the bounding sphere, stratified and inverse-CDF samples.

Shapes: ``R`` rays, ``S`` samples per ray; depths ``z`` are distances along unit directions.
"""

from __future__ import annotations

import torch


def near_far_sphere(origins: torch.Tensor, dirs: torch.Tensor, radius: float = 1.0
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, 3), (R, 3) unit -> near, far (R,): the segment of length ``2 * radius`` centred at
    the point of the ray closest to the origin (as NeuS does); it contains the chord through the
    bounding sphere whenever the ray hits it. ``near`` is clamped to >= 0."""
    mid = -(origins * dirs).sum(-1)
    near = (mid - radius).clamp_min(0.0)
    far = (mid + radius).clamp_min(near + 1e-4)
    return near, far


def stratified_depths(near: torch.Tensor, far: torch.Tensor, n: int, *, perturb: bool,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """(R,), (R,) -> (R, n) sorted depths, evenly spaced; with ``perturb`` each ray is shifted by one
    random offset in [-0.5, 0.5) of the spacing (NeuS)."""
    t = torch.linspace(0.0, 1.0, n, device=near.device)
    z = near[:, None] + (far - near)[:, None] * t[None, :]
    if perturb:
        shift = torch.rand(near.shape[0], 1, generator=generator, device=near.device) - 0.5
        z = z + shift * (far - near)[:, None] / max(n - 1, 1)
    return z


def sample_pdf(bins: torch.Tensor, weights: torch.Tensor, n: int) -> torch.Tensor:
    """Inverse-CDF sampling, deterministic (stratified centres of the CDF).

    bins (R, S) sorted depths, weights (R, S - 1) for the intervals -> (R, n) depths.
    """
    w = weights + 1e-5
    pdf = w / w.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, -1)], -1)     # (R, S)
    u = torch.linspace(0.5 / n, 1.0 - 0.5 / n, n, device=bins.device).expand(bins.shape[0], n).contiguous()
    idx = torch.searchsorted(cdf, u, right=True)
    below = (idx - 1).clamp_min(0)
    above = idx.clamp_max(cdf.shape[-1] - 1)
    cdf_b, cdf_a = cdf.gather(1, below), cdf.gather(1, above)
    bin_b, bin_a = bins.gather(1, below), bins.gather(1, above)
    denom = cdf_a - cdf_b
    denom = torch.where(denom < 1e-5, torch.ones_like(denom), denom)
    return bin_b + (u - cdf_b) / denom * (bin_a - bin_b)


def near_far_box(origins: torch.Tensor, dirs: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test: (R, 3), (R, 3) unit, box corners (3,) -> near, far (R,) of the ray's segment
    inside the box, ``near`` clamped to >= 0; ``far <= near`` where the ray misses it."""
    inv = 1.0 / torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    t0, t1 = (lo - origins) * inv, (hi - origins) * inv
    near = torch.minimum(t0, t1).amax(-1).clamp_min(0.0)
    far = torch.maximum(t0, t1).amin(-1)
    return near, far
