"""Volume-integration light visibility (the paper's ablation baseline, NeuS weights).

Along the shadow ray x + t w, t in [``near``, T] (T: where the ray leaves the bounding sphere,
as L-Tracing's start; the official code uses [0.001, 0.5]), 64 stratified samples give NeuS
weights from the SDF with the logistic CDF Phi_s(f) = sigmoid(s f), fixed s = 100:
alpha_i = max((Phi(f_i) - Phi(f_{i+1})) / Phi(f_i), 0), w_i = alpha_i prod_{j<i} (1 - alpha_j);
then 128 importance samples are drawn from those weights (inverse CDF), and the visibility is
1 - sum of the weights over all 192 sorted samples. Continuous in [0, 1]; torch, any device.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.base import SDF
from ltcli.tracing.pairs import front_facing_cos
from ltcli.tracing.params import LTraceParams, start_distances


@dataclass(frozen=True)
class VolumeParams:
    """Sample counts, NeuS sharpness s, start offset; ``start``/``sphere_radius`` as L-Tracing."""

    n_coarse: int = 64
    n_fine: int = 128
    s: float = 100.0
    near: float = 1e-3
    start: float | None = None
    sphere_radius: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_coarse < 2 or self.n_fine < 0:
            raise LtraceError("volume integration needs >= 2 coarse samples and >= 0 importance samples")
        if not self.s > 0:
            raise LtraceError(f"NeuS sharpness s must be positive, got {self.s}")


def neus_weights(sdf_vals: torch.Tensor, s: float) -> torch.Tensor:
    """NeuS discrete weights (R, S-1) from SDF samples (R, S) ordered along the ray."""
    cdf = torch.sigmoid(sdf_vals * s)
    alpha = ((cdf[:, :-1] - cdf[:, 1:]) / (cdf[:, :-1] + 1e-10)).clamp(min=0.0)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], dim=1), dim=1)[:, :-1]
    return alpha * trans


def sample_pdf(bins: torch.Tensor, weights: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """Inverse-CDF samples (R, n) from piecewise-constant weights (R, B-1) over bins (R, B)."""
    w = weights + 1e-5
    pdf = w / w.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, -1)], -1)
    u = torch.rand(cdf.shape[0], n, generator=gen, device="cpu").to(cdf.device, cdf.dtype)
    idx = torch.searchsorted(cdf.contiguous(), u.contiguous(), right=True)
    below = (idx - 1).clamp(min=0)
    above = idx.clamp(max=cdf.shape[-1] - 1)
    c0, c1 = torch.gather(cdf, 1, below), torch.gather(cdf, 1, above)
    b0, b1 = torch.gather(bins, 1, below), torch.gather(bins, 1, above)
    den = torch.where(c1 - c0 < 1e-5, torch.ones_like(c0), c1 - c0)
    return b0 + (u - c0) / den * (b1 - b0)


def _ray_vis(sdf: SDF, o: torch.Tensor, w: torch.Tensor, far: torch.Tensor, vp: VolumeParams,
             gen: torch.Generator) -> torch.Tensor:
    r = o.shape[0]
    k = torch.arange(vp.n_coarse, device=o.device, dtype=o.dtype)
    jit = torch.rand(r, vp.n_coarse, generator=gen, device="cpu").to(o.device, o.dtype)
    span = (far - vp.near).clamp(min=0)[:, None]
    d_c = vp.near + span * (k[None] + jit) / vp.n_coarse
    f_c = sdf((o[:, None] + d_c[..., None] * w[:, None]).reshape(-1, 3)).reshape(r, -1)
    d_all = d_c
    if vp.n_fine > 0:
        d_f = sample_pdf(d_c, neus_weights(f_c, vp.s), vp.n_fine, gen)
        d_all, _ = torch.sort(torch.cat([d_c, d_f], -1), -1)
    f_all = sdf((o[:, None] + d_all[..., None] * w[:, None]).reshape(-1, 3)).reshape(r, -1)
    return (1.0 - neus_weights(f_all, vp.s).sum(-1)).clamp(0.0, 1.0)


def volume_visibility(sdf: SDF, points: np.ndarray, normals: np.ndarray, dirs: np.ndarray, vp: VolumeParams,
                      device: torch.device | str = "cpu", chunk_rays: int = 1 << 14) -> np.ndarray:
    """Visibility (P, L) float32 in [0, 1] of directions (L,3) from points (P,3) with unit normals
    (P,3); 0 for back-facing pairs (n.w <= 0)."""
    gen = torch.Generator().manual_seed(vp.seed)
    lt = LTraceParams(start=vp.start, sphere_radius=vp.sphere_radius)
    out = np.zeros((points.shape[0], dirs.shape[0]), np.float32)
    pi, li = np.nonzero(front_facing_cos(normals, dirs) > 0)
    far = start_distances(points[pi], dirs[li], lt)
    with torch.no_grad():
        for s in range(0, pi.shape[0], chunk_rays):
            sl = slice(s, s + chunk_rays)
            o = torch.as_tensor(points[pi[sl]], dtype=torch.float32, device=device)
            w = torch.as_tensor(dirs[li[sl]], dtype=torch.float32, device=device)
            fr = torch.as_tensor(far[sl], dtype=torch.float32, device=device)
            out[pi[sl], li[sl]] = _ray_vis(sdf, o, w, fr, vp, gen).cpu().numpy()
    return out
