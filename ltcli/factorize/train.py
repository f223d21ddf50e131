"""The factorization model and its optimization loop.

Rendered radiance at a surface sample (x, n, wo, V):
    rgb(x) = sum over front-lit, visible texels k of L_k V_k (albedo(x)/pi + f_spec(x, w_k, wo)) cos dOmega_k
(``ltcli.reflectance.shading``). Loss per step on ``rays`` random foreground samples:
    sRGB MSE(rgb, observed) + w_albedo * L1(albedo(x), albedo(x + s eps))
                            + w_brdf * L1(params(x), params(x + s eps)) + w_tv * TV(light)
with eps ~ N(0, I_3), s = ``jitter_std`` (scene units): the *point* is jittered, x + s eps.
The light starts as the constant that renders the observed mean brightness with albedo 0.4
and no specular (``initial_light``), and moves with ``light_lr_scale`` x the network lr: Adam
steps are ~lr in parameter units, and an HDR light (a sun 10-100x the sky) would otherwise
need thousands of steps to grow (measured on the oracle scene in the tests).
Weights: ``paper`` (the L-Tracing code's surfactor.yaml: 0.005 / 0.002 / 5e-6, jitter 0.01)
or ``nerfactor`` (nerfactor.ini: 0.01 / 0.01 / 5e-6, jitter 0.01). Adam at a constant lr for all
networks and the light (supplementary §3.2: 5e-3); the light is projected onto L >= 0 after
each step. Presets: ``paper`` = 5000 iterations x 2048 rays; ``fast`` = 1500 x 1024 (CPU).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from ltcli.factorize.losses import light_tv, rgb_loss, smooth_loss
from ltcli.factorize.models import AlbedoNet, LightParam, make_spec
from ltcli.factorize.samples import SurfaceSamples
from ltcli.lights import LightGrid
from ltcli.reflectance.prior import BRDFPrior
from ltcli.reflectance.shading import contributing_pairs, grid_tensors, shade


@dataclass(frozen=True)
class LossWeights:
    albedo_smooth: float
    brdf_smooth: float
    light_tv: float
    jitter_std: float


LOSS_WEIGHTS = {"paper": LossWeights(0.005, 0.002, 5e-6, 0.01),
                "nerfactor": LossWeights(0.01, 0.01, 5e-6, 0.01)}
PRESETS = {"paper": {"iters": 5000, "rays": 2048}, "fast": {"iters": 1500, "rays": 1024}}


@dataclass
class FactorizeConfig:
    brdf: str = "ggx"
    iters: int = 1500
    rays: int = 1024
    lr: float = 5e-3
    light_lr_scale: float = 10.0
    weights: str = "paper"
    albedo_smooth: float | None = None      # None: from ``weights``
    brdf_smooth: float | None = None
    light_tv: float | None = None
    jitter_std: float | None = None
    seed: int = 0
    device: str = "cpu"

    def loss_weights(self) -> LossWeights:
        """The ``weights`` table entry with any explicit override applied."""
        if self.weights not in LOSS_WEIGHTS:
            raise ValueError(f"unknown loss weights {self.weights!r} ({', '.join(LOSS_WEIGHTS)})")
        base = asdict(LOSS_WEIGHTS[self.weights])
        base.update({k: getattr(self, k) for k in base if getattr(self, k) is not None})
        return LossWeights(**base)

    @staticmethod
    def from_preset(preset: str, **overrides: object) -> "FactorizeConfig":
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r} ({', '.join(PRESETS)})")
        kw = dict(PRESETS[preset])
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return FactorizeConfig(**kw)  # type: ignore[arg-type]

    def to_dict(self) -> dict:
        return asdict(self)


class Factorizer(nn.Module):
    """Albedo net + specular model + light on an h x w grid."""

    def __init__(self, grid: LightGrid, brdf: str, prior: BRDFPrior | None = None, light_init: float = 1.0) -> None:
        super().__init__()
        self.grid = grid
        self.albedo = AlbedoNet()
        self.spec = make_spec(brdf, prior)
        self.light = LightParam(grid.n, light_init)
        dirs, _ = grid_tensors(grid)
        self.register_buffer("dirs", dirs)

    @property
    def kind(self) -> str:
        return self.spec.kind

    def render(self, x: torch.Tensor, n: torch.Tensor, wo: torch.Tensor, vis: torch.Tensor,
               albedo: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
        """Radiance (P, 3) from per-sample albedo (P, 3) and BRDF params (P, k); vis (P, L) in [0, 1]."""
        pairs = contributing_pairs(n, vis, self.grid)
        brdf = albedo[pairs.point] / math.pi
        if self.spec.n_params > 0:
            pn, pwo = n[pairs.point], wo[pairs.point]
            brdf = brdf + self.spec.brdf(params[pairs.point], pn, self.dirs[pairs.texel], pwo)
        return shade(self.light(), pairs, brdf)

    def forward(self, x: torch.Tensor, n: torch.Tensor, wo: torch.Tensor, vis: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(rgb (P, 3), albedo (P, 3), params (P, k))."""
        albedo, params = self.albedo(x), self.spec.params(x)
        return self.render(x, n, wo, vis, albedo, params), albedo, params


@dataclass
class FitResult:
    model: Factorizer
    history: dict[str, list[float]] = field(default_factory=dict)
    wall_s: float = 0.0
    s_per_iter: float = 0.0


def _batch(samples: SurfaceSamples, idx: torch.Tensor, device: str) -> tuple[torch.Tensor, ...]:
    return (samples.points[idx].to(device), samples.normals[idx].to(device), samples.view_dirs[idx].to(device),
            samples.visibility(idx).to(device), samples.rgb[idx].to(device))


def initial_light(samples: SurfaceSamples, grid: LightGrid, albedo: float = 0.4) -> float:
    """Constant light c with mean over samples of c (albedo/pi) sum_k V cos dOmega = mean rgb."""
    dirs, dw = grid_tensors(grid)
    step = max(1, len(samples) // 20000)
    idx = torch.arange(0, len(samples), step)
    irr = (((samples.normals[idx] @ dirs.T).clamp_min(0) * samples.visibility(idx)) * dw).sum(1).mean()
    return float(samples.rgb[idx].mean() / (albedo / math.pi * irr.clamp_min(1e-8)))


def fit(samples: SurfaceSamples, grid: LightGrid, config: FactorizeConfig, prior: BRDFPrior | None = None,
        progress: Callable[[int, dict[str, float]], None] | None = None,
        fixed_light: torch.Tensor | None = None,
        online: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None) -> FitResult:
    """Optimize a Factorizer on ``samples`` (train split). ``progress(step, losses)`` per step.
    ``fixed_light`` (L, 3): a known light, not optimized (NeRFactor's "gtlight" variant).
    ``online(points (B, 3), normals (B, 3)) -> V (B, L)``: visibility recomputed for every batch
    (``ltcli.factorize.online``) instead of the samples' stored maps (timed inside the step)."""
    if len(samples) == 0:
        raise ValueError("no surface samples to factorize")
    if samples.vis.shape[1] != grid.n:
        raise ValueError(f"visibility has {samples.vis.shape[1]} texels, the light grid {grid.h}x{grid.w} has {grid.n}")
    w = config.loss_weights()
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    model = Factorizer(grid, config.brdf, prior, initial_light(samples, grid)).to(config.device)
    nets = [p for name, p in model.named_parameters() if p.requires_grad and not name.startswith("light.")]
    groups = [{"params": nets, "lr": config.lr}]
    if fixed_light is None:
        groups.append({"params": list(model.light.parameters()), "lr": config.lr * config.light_lr_scale})
    else:
        if fixed_light.shape != (grid.n, 3):
            raise ValueError(f"fixed light must be ({grid.n}, 3), got {tuple(fixed_light.shape)}")
        with torch.no_grad():
            model.light.value.copy_(fixed_light)
        model.light.value.requires_grad_(False)
    opt = torch.optim.Adam(groups)
    hist: dict[str, list[float]] = {"loss": [], "rgb": []}
    t0 = time.perf_counter()
    for step in range(config.iters):
        idx = torch.randint(0, len(samples), (min(config.rays, len(samples)),), generator=gen)
        x, n, wo, vis, rgb = _batch(samples, idx, config.device)
        if online is not None:
            vis = online(x, n)
        pred, albedo, par = model(x, n, wo, vis)
        x_j = x + w.jitter_std * torch.randn(x.shape, generator=gen).to(x.device)
        l_rgb = rgb_loss(pred, rgb)
        loss = (l_rgb + w.albedo_smooth * smooth_loss(albedo, model.albedo(x_j))
                + w.brdf_smooth * smooth_loss(par, model.spec.params(x_j))
                + w.light_tv * light_tv(model.light(), grid.h, grid.w))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        model.light.project()
        hist["loss"].append(loss.item())
        hist["rgb"].append(l_rgb.item())
        if progress is not None:
            progress(step, {"loss": hist["loss"][-1], "rgb": hist["rgb"][-1]})
    wall = time.perf_counter() - t0
    return FitResult(model, hist, wall, wall / max(config.iters, 1))


@torch.no_grad()
def predict(model: Factorizer, samples: SurfaceSamples, chunk: int = 4096, device: str = "cpu"
            ) -> dict[str, torch.Tensor]:
    """{"rgb", "albedo", "params"} for every sample, (P, 3 | 3 | k) float32 on the CPU."""
    out: dict[str, list[torch.Tensor]] = {"rgb": [], "albedo": [], "params": []}
    for s in range(0, len(samples), chunk):
        idx = torch.arange(s, min(s + chunk, len(samples)))
        x, n, wo, vis, _ = _batch(samples, idx, device)
        rgb, albedo, par = model(x, n, wo, vis)
        for k, v in (("rgb", rgb), ("albedo", albedo), ("params", par)):
            out[k].append(v.cpu())
    return {k: torch.cat(v) for k, v in out.items()}


def validation_error(model: Factorizer, samples: SurfaceSamples, device: str = "cpu") -> float:
    """sRGB MSE (the training reconstruction term) of the re-rendered samples."""
    return float(rgb_loss(predict(model, samples, device=device)["rgb"], samples.rgb))
