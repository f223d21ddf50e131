"""Training the BRDF prior as an auto-decoder, and fitting a latent to a new material.

Auto-decoder (NeRFactor): one latent per training material, optimized jointly with the MLP;
loss = mean squared error in tau space (``prior.tau``, log reflectance) on random Rusinkiewicz
samples above the horizon. Samples: theta_h = (pi/2) u^2 (dense near the specular peak, as
MERL's bins), theta_d = (pi/2) u, phi_d = 2 pi u, with the pair kept when both wi and wo are
above the surface. Targets: analytic materials (``family``) or MERL tables (RGB mean =
achromatic, nearest bin, bins without data dropped).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import torch
from torch.nn.functional import softplus

from ltcli.lights import LightGrid
from ltcli.reflectance.family import AnalyticMaterial
from ltcli.reflectance.merl import MerlBRDF
from ltcli.reflectance.prior import BRDFPrior, PriorConfig, tau
from ltcli.reflectance.rusink import rusinkiewicz_to_local
from ltcli.reflectance.shading import grid_tensors

#: a target: rusink (S, 3) float64 -> (values (S,) 1/sr, valid (S,) bool)
Target = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
_Z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


@dataclass
class PretrainConfig:
    steps: int = 2000
    samples_per_material: int = 256
    lr: float = 5e-3
    lr_final: float = 2.5e-4
    latent_lr: float = 1e-2
    seed: int = 0


def analytic_target(mat: AnalyticMaterial) -> Target:
    def target(rusink: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        wi, wo = rusinkiewicz_to_local(rusink)
        return mat(_Z, wi, wo), torch.ones(rusink.shape[0], dtype=torch.bool)
    return target


def merl_target(brdf: MerlBRDF) -> Target:
    valid_tbl = torch.as_tensor(brdf.valid)

    def target(rusink: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i_h, i_d, i_p = brdf.bin_index(rusink)
        return brdf.lookup(rusink).mean(-1), valid_tbl[i_h, i_d, i_p]
    return target


def sample_rusink(m: int, gen: torch.Generator) -> torch.Tensor:
    """(<= m, 3) float64 Rusinkiewicz samples with both directions above the horizon."""
    u = torch.rand(m, 3, generator=gen, dtype=torch.float64)
    r = torch.stack([2 * math.pi * u[:, 2], (math.pi / 2) * u[:, 0] ** 2, (math.pi / 2) * u[:, 1]], dim=-1)
    wi, wo = rusinkiewicz_to_local(r)
    return r[(wi[:, 2] > 1e-4) & (wo[:, 2] > 1e-4)]


def _targets(targets: Sequence[Target], rusink: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    vals, masks = zip(*(t(rusink) for t in targets))
    return torch.stack(vals).float(), torch.stack(masks)


def pretrain(targets: Sequence[Target], names: Sequence[str], config: PretrainConfig,
             prior_config: PriorConfig | None = None,
             progress: Callable[[int, float], None] | None = None) -> tuple[BRDFPrior, list[float]]:
    """Train a prior on ``targets`` (one latent each). Returns (prior with train_latents, loss per step)."""
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    prior = BRDFPrior(prior_config)
    k = len(targets)
    raw = torch.nn.Parameter(torch.randn(k, prior.config.latent_dim) * 0.01)   # z = softplus(raw) ~ 0.69
    opt = torch.optim.Adam([{"params": prior.mlp.parameters(), "lr": config.lr},
                            {"params": [raw], "lr": config.latent_lr}])
    decay = (config.lr_final / config.lr) ** (1.0 / max(config.steps, 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, decay)
    history = []
    for step in range(config.steps):
        r = sample_rusink(config.samples_per_material * 2, gen)[: config.samples_per_material]
        f, valid = _targets(targets, r)                                   # (K, S)
        z = softplus(raw)[:, None, :].expand(k, r.shape[0], -1).reshape(-1, raw.shape[1])
        pred = prior.log_value(z, r.float().repeat(k, 1)).view(k, -1)
        err = (pred - tau(f)) ** 2
        loss = (err * valid).sum() / valid.sum().clamp_min(1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        history.append(loss.item())
        if progress is not None:
            progress(step, history[-1])
    prior.train_latents = softplus(raw).detach().clone()
    prior.train_names = list(names)
    return prior, history


def fit_latent(prior: BRDFPrior, target: Target, steps: int = 300, samples: int = 4096,
               lr: float = 3e-2, seed: int = 0) -> torch.Tensor:
    """Fit only a latent z (latent_dim,) >= 0 to ``target`` with the MLP frozen."""
    gen = torch.Generator().manual_seed(seed)
    r = sample_rusink(samples * 2, gen)[:samples]
    f, valid = _targets([target], r)
    goal = tau(f[0])[valid[0]]
    r = r[valid[0]].float()
    init = prior.mean_latent().clamp_min(1e-3)
    raw = torch.nn.Parameter(torch.log(torch.expm1(init)))                  # softplus^-1
    opt = torch.optim.Adam([raw], lr=lr)
    for _ in range(steps):
        z = softplus(raw).expand(r.shape[0], -1)
        loss = ((prior.log_value(z, r)[:, 0] - goal) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return softplus(raw).detach()


def reproduction_error(prior: BRDFPrior, z: torch.Tensor, mat: AnalyticMaterial, grid: LightGrid,
                       n_views: int = 64, seed: int = 1) -> dict[str, float]:
    """How well prior(z) reproduces ``mat``: tau-space RMSE on random samples, and the relative
    error of the specular radiance it renders (n = +Z, ``n_views`` random view directions, a
    light of random positive texel values on ``grid``) -- the quantity factorization sees."""
    gen = torch.Generator().manual_seed(seed)
    r = sample_rusink(8192, gen)
    truth, _ = analytic_target(mat)(r)
    with torch.no_grad():
        pred = prior(z.expand(r.shape[0], -1), r.float())[:, 0].double()
        rmse = float(((tau(pred) - tau(truth)) ** 2).mean().sqrt())
        dirs, dw = grid_tensors(grid, dtype=torch.float64)
        light = torch.rand(grid.n, generator=gen, dtype=torch.float64)
        th = torch.acos(torch.rand(n_views, generator=gen, dtype=torch.float64).clamp(0.05, 1.0))
        ph = 2 * math.pi * torch.rand(n_views, generator=gen, dtype=torch.float64)
        wo = torch.stack([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()], -1)
        wi = dirs[None].expand(n_views, -1, -1).reshape(-1, 3)
        wo_r = wo[:, None].expand(-1, grid.n, -1).reshape(-1, 3)
        n = _Z.expand_as(wi)
        w = (light * dw * dirs[:, 2].clamp_min(0))[None].expand(n_views, -1).reshape(-1)
        f_true = mat(n, wi, wo_r)
        f_pred = prior.evaluate(z.float().expand(wi.shape[0], -1), n.float(), wi.float(), wo_r.float())[:, 0].double()
        rad_t = (f_true * w).view(n_views, -1).sum(1)
        rad_p = (f_pred * w).view(n_views, -1).sum(1)
    rel = (rad_p - rad_t).abs() / rad_t.clamp_min(1e-6)
    return {"tau_rmse": rmse, "render_rel_err_mean": float(rel.mean()), "render_rel_err_max": float(rel.max()),
            "render_mean_true": float(rad_t.mean())}


def config_dict(config: PretrainConfig) -> dict:
    return asdict(config)


def timed(fn: Callable[[], object]) -> tuple[object, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0
