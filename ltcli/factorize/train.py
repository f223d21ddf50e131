"""The factorization model and its optimization loop.

Rendered radiance at a surface sample (x, n, wo, V):
    rgb(x) = sum over front-lit, visible texels k of L_k V_k (albedo(x)/pi + f_spec(x, w_k, wo)) cos dOmega_k
(``ltcli.reflectance.shading``). Loss per step on ``rays`` random foreground samples:
    sRGB MSE(rgb, observed) + w_albedo * L1(albedo(x), albedo(x + s eps))
                            + w_brdf * L1(params(x), params(x + s eps)) + w_tv * TV(light)
with eps ~ N(0, I_3), s = ``jitter_std`` (scene units): the *point* is jittered, x + s eps.
The light starts (``light_init``) at ``intrinsic``, the light whose implied albedo pi rgb / E_L
is smoothest (``ltcli.factorize.light_init``: the smoothness prior with the albedo profiled
out; a Lambertian model's own prior, so the default for ``lambert``), or at ``constant``, the
constant that renders the observed mean brightness with albedo 0.4 and no specular (the
default for ``ggx`` / ``latent``: the Lambertian intrinsic solve would leave their highlights
to the albedo). It then moves with ``light_lr_scale`` x the network lr: by default 0 from the
intrinsic light, since on the blocks oracle every joint light update tried drifted it toward a
constant and cost albedo PSNR (one-off driver runs, the warm-up and log-smoothness code since
removed: 30.0 dB aligned with the light kept; optimized: 26.2 dB at lr
scale 10, 26.7 dB at scale 1 after a 30 % warm-up with it kept, 26.8 dB adding a
scale-invariant log-albedo smoothness: the free light fits the images' footprint and noise
residue instead), and 10 from the constant one (Adam steps are ~lr in parameter units; an HDR
light would otherwise need thousands of steps to grow). From the intrinsic light the albedo
net starts at the median albedo that light implies (``AlbedoNet.start_at``: the light's gauge
puts the brightest albedos near the top of the range, and from the default 0.415 the sigmoid
saturated at 0.8 within 60 steps on the stage test's sphere).
Weights: ``paper`` (the L-Tracing code's surfactor.yaml: 0.005 / 0.002 / 5e-6, jitter 0.01)
or ``nerfactor`` (nerfactor.ini: 0.01 / 0.01 / 5e-6, jitter 0.01). Adam at a constant lr for all
networks (supplementary §3.2: 5e-3); a moving light is projected onto L >= 0 after each step.
Presets: ``paper`` = 5000 iterations x 2048 rays; ``fast`` = 1500 x 1024 (CPU).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from ltcli.factorize.light_init import constant_light, implied_albedo, intrinsic_light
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
LIGHT_INITS = ("intrinsic", "constant")
PRESETS = {"paper": {"iters": 5000, "rays": 2048}, "fast": {"iters": 1500, "rays": 1024}}


@dataclass
class FactorizeConfig:
    brdf: str = "ggx"
    iters: int = 1500
    rays: int = 1024
    lr: float = 5e-3
    light_lr_scale: float | None = None      # None: ``moving_light_lr_scale()`` (module docstring)
    weights: str = "paper"
    albedo_smooth: float | None = None      # None: from ``weights``
    brdf_smooth: float | None = None
    light_tv: float | None = None
    jitter_std: float | None = None
    light_init: str | None = None            # None: ``start_light()``
    seed: int = 0
    device: str = "cpu"

    def start_light(self) -> str:
        """``light_init`` or by default ``intrinsic`` for ``lambert`` (the intrinsic solve is a
        Lambertian model's own prior), ``constant`` for the specular models."""
        if self.light_init is not None:
            return self.light_init
        return "intrinsic" if self.brdf == "lambert" else "constant"

    def moving_light_lr_scale(self) -> float:
        """``light_lr_scale`` or by default 0 (the light stays at its start) from the
        ``intrinsic`` light, 10 from the ``constant`` one."""
        if self.light_lr_scale is not None:
            return self.light_lr_scale
        return 0.0 if self.start_light() == "intrinsic" else 10.0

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


def initial_light(samples: SurfaceSamples, grid: LightGrid, kind: str, seed: int = 0) -> torch.Tensor:
    """The light (L, 3) linear RGB a fit starts from (``kind`` in ``LIGHT_INITS``)."""
    if kind == "intrinsic":
        return intrinsic_light(samples, grid, seed=seed)
    if kind == "constant":
        return torch.full((grid.n, 3), constant_light(samples, grid))
    raise ValueError(f"unknown light init {kind!r} ({', '.join(LIGHT_INITS)})")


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
    model = Factorizer(grid, config.brdf, prior).to(config.device)
    nets = [p for name, p in model.named_parameters() if p.requires_grad and not name.startswith("light.")]
    groups = [{"params": nets, "lr": config.lr}]
    light0 = fixed_light
    if light0 is None:
        light0 = initial_light(samples, grid, config.start_light(), config.seed)
        if config.start_light() == "intrinsic":     # the albedo starts at the median the light implies
            probe = torch.arange(0, len(samples), max(1, len(samples) // 16384))
            model.albedo.start_at(implied_albedo(samples, grid, light0, probe).median(0).values.to(config.device))
        if config.moving_light_lr_scale() > 0:
            groups.append({"params": list(model.light.parameters()), "lr": config.lr * config.moving_light_lr_scale()})
    elif light0.shape != (grid.n, 3):
        raise ValueError(f"fixed light must be ({grid.n}, 3), got {tuple(light0.shape)}")
    with torch.no_grad():
        model.light.value.copy_(light0)
    model.light.value.requires_grad_(len(groups) > 1)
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
