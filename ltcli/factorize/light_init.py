"""The light's starting point: the light whose implied albedo is smoothest.

Under a Lambertian model the images fix only the product albedo x irradiance: for any light L
the albedo a_L(x) = pi rgb(x) / E_L(x), E_L(x) = sum_k L_k V_k(x) max(0, n.w_k) dOmega_k, renders
them exactly. What singles out the true light is the prior the smoothness loss encodes: albedo
does not jump where the normal or the shadowing does (face edges, shadow boundaries), while a
wrong light makes a_L jump there. Joint gradient descent moves along that valley only through
the weak smoothness term, so the light stays near its start (measured on the blocks oracle: a
constant start stays ~constant, light correlation 0.41, albedo aligned 26.1 dB; 3x the steps
or 5x the light lr make it worse). ``intrinsic_light`` instead minimizes the smoothness of the
implied albedo over the light directly, with the albedo profiled out:

    J(L) = mean over jitter pairs (i, j) of |log a_L(x_i) - log a_L(x_j)|  (per RGB channel)
           + tv * mean |TV(log L)|

pairs (i, j): j the sample nearest to x_i + s eps, eps ~ N(0, I_3), kept when |x_j - x_i| < 3 s
(the jitter smoothness loss's pairs, scene units). L = exp(theta) (positive, and J is invariant
to a per-channel scale, the albedo/light gauge, so log space is its natural parameterization),
Adam on theta from a constant. The log-space TV fills texels no sample sees. The gauge is then
fixed by the albedo model's range [0.03, 0.8]: per channel, the light is scaled so that the
99th percentile of the implied albedo is 0.7 (a light that leaves the brightest albedos above
the range would be pushed to grow during the fit, and the darkest onto the floor; matching the
constant light's mean irradiance per channel instead left the blue albedo above 0.8 under the
oracle's blue sky). Measured with the lambert fit on top (`ltrace bench factorize --views 16
--eval-views 4 --res 128 --spp 256 --no-online`): albedo aligned 30.24 dB, raw 25.36 dB, light
correlation 0.88, against 26.08 / 14.79 / 0.41 from the constant start.
"""

from __future__ import annotations

import math

import torch
from scipy.spatial import cKDTree

from ltcli.factorize.samples import SurfaceSamples
from ltcli.lights import LightGrid
from ltcli.reflectance.shading import grid_tensors

LOG_EPS = 1e-4      # floor of rgb (linear) and irradiance before the log
GAUGE_QUANTILE, GAUGE_ALBEDO = 0.99, 0.7    # the implied albedo's 99th percentile, per channel
GAUGE_SAMPLES = 16384                       # (torch.quantile's input limit is 2^24 elements)


def light_transport(samples: SurfaceSamples, grid: LightGrid, idx: torch.Tensor) -> torch.Tensor:
    """(|idx|, L) float32: V_k max(0, n.w_k) dOmega_k (sr), so E = W @ L."""
    dirs, dw = grid_tensors(grid)
    return (samples.normals[idx] @ dirs.T).clamp_min(0) * samples.visibility(idx) * dw


def constant_light(samples: SurfaceSamples, grid: LightGrid, albedo: float = 0.4) -> float:
    """Constant light c with mean over samples of c (albedo/pi) sum_k V cos dOmega = mean rgb."""
    step = max(1, len(samples) // 20000)
    idx = torch.arange(0, len(samples), step)
    irr = light_transport(samples, grid, idx).sum(1).mean()
    return float(samples.rgb[idx].mean() / (albedo / math.pi * irr.clamp_min(1e-8)))


def jitter_pairs(points: torch.Tensor, jitter: float, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """(i, j) int64: for each point i, j the nearest other point to x_i + jitter * eps, kept when
    |x_j - x_i| < 3 jitter."""
    tree = cKDTree(points.numpy())
    q = points + jitter * torch.randn(points.shape, generator=gen)
    _, j = tree.query(q.numpy(), k=1)
    j = torch.as_tensor(j, dtype=torch.int64)
    i = torch.arange(len(points))
    ok = (j != i) & ((points[j] - points).norm(dim=1) < 3 * jitter)
    return i[ok], j[ok]


def intrinsic_light(samples: SurfaceSamples, grid: LightGrid, jitter: float = 0.03, tv: float = 0.03,
                    steps: int = 300, lr: float = 0.05, max_samples: int = 32768, seed: int = 0) -> torch.Tensor:
    """(L, 3) float32 linear RGB light minimizing J (module docstring) on at most ``max_samples``
    random samples, in the gauge of ``constant_light``."""
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(samples), generator=gen)[:max_samples]
    W = light_transport(samples, grid, idx)
    log_rgb = samples.rgb[idx].clamp_min(LOG_EPS).log()
    i, j = jitter_pairs(samples.points[idx], jitter, gen)
    theta = torch.zeros(grid.n, 3, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=lr)
    for _ in range(steps if len(i) else 0):
        log_a = log_rgb - (W @ theta.exp()).clamp_min(LOG_EPS).log()
        img = theta.view(grid.h, grid.w, 3)
        tv_term = (img[1:] - img[:-1]).abs().mean() + (img - torch.roll(img, 1, dims=1)).abs().mean()
        loss = (log_a[i] - log_a[j]).abs().mean() + tv * tv_term
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    light = theta.detach().exp()
    q = torch.quantile(implied_albedo(samples, grid, light, idx[:GAUGE_SAMPLES]), GAUGE_QUANTILE, dim=0)
    return (light * (q.clamp_min(1e-12) / GAUGE_ALBEDO)).float()


def implied_albedo(samples: SurfaceSamples, grid: LightGrid, light: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(|idx|, 3) linear albedo pi rgb / E_L that renders the samples ``idx`` exactly under
    ``light`` (L, 3) with a Lambertian BRDF (unclipped)."""
    return math.pi * samples.rgb[idx] / (light_transport(samples, grid, idx) @ light).clamp_min(1e-12)

