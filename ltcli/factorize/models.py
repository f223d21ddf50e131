"""Factorization networks (supplementary §3.1, NeRFactor): albedo, specular BRDF, light.

- ``AlbedoNet``: PE(x) with 10 frequencies -> 4 x 128 ReLU MLP (input skip into the 3rd layer)
  -> sigmoid, mapped to [0.03, 0.8] (linear reflectance, per RGB channel).
- Specular models (``kind``), each ``params(x) -> (P, k)`` (what the smoothness loss compares
  at x and x + sigma * eps) and ``brdf(params, n, wi, wo) -> (M, 1)`` achromatic f_spec, 1/sr:
  ``lambert`` (k = 0, f_spec = 0), ``ggx`` (k = 2: GGX width alpha in [0.02, 1] and specular
  level f0 in [0, 1], Schlick Fresnel, from a 4 x 128 MLP), ``latent`` (k = 3: the material
  latent MLP, 4 x 128, Softplus(beta=1), into the frozen BRDF prior).
- ``LightParam``: the H x W x 3 environment light (linear RGB radiance), a free tensor kept
  non-negative by projection after every optimizer step (``project``), NeRFactor's clip;
  ``fit`` sets its start (``ltcli.factorize.train``: the intrinsic light or a constant).
Points x are in the normalized scene frame (inside the unit sphere).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.functional import softplus

from ltcli.fields.encoding import encoded_dim, frequency_encoding
from ltcli.reflectance import lobes
from ltcli.reflectance.mlp import SkipMLP
from ltcli.reflectance.prior import BRDFPrior

ALBEDO_MIN, ALBEDO_MAX = 0.03, 0.8
XYZ_FREQS = 10
ALPHA_MIN, ALPHA_MAX = 0.02, 1.0
BRDF_KINDS = ("lambert", "ggx", "latent")


class PointMLP(nn.Module):
    """x (P, 3) -> PE (10 freqs) -> 4 x 128 MLP (skip into the 3rd layer) -> (P, d_out), linear."""

    def __init__(self, d_out: int, width: int = 128, depth: int = 4) -> None:
        super().__init__()
        self.mlp = SkipMLP(encoded_dim(3, XYZ_FREQS), d_out, width, depth, skip_at=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(frequency_encoding(x, XYZ_FREQS))


class AlbedoNet(nn.Module):
    """x (P, 3) -> albedo (P, 3) in [0.03, 0.8]."""

    def __init__(self) -> None:
        super().__init__()
        self.net = PointMLP(3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ALBEDO_MIN + (ALBEDO_MAX - ALBEDO_MIN) * torch.sigmoid(self.net(x))

    @torch.no_grad()
    def start_at(self, albedo: torch.Tensor) -> None:
        """Set the head bias so that a zero hidden output maps to ``albedo`` (3,) linear RGB
        (clamped 1 % inside the range)."""
        u = ((albedo - ALBEDO_MIN) / (ALBEDO_MAX - ALBEDO_MIN)).clamp(0.01, 0.99)
        self.net.mlp.head.bias.copy_(torch.logit(u))


class LambertSpec(nn.Module):
    kind = "lambert"
    n_params = 0

    def params(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_zeros(x.shape[0], 0)

    def brdf(self, params: torch.Tensor, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
        return n.new_zeros(n.shape[0], 1)


class GGXSpec(nn.Module):
    """Per-point GGX: params (P, 2) = (alpha in [0.02, 1], f0 in [0, 1])."""

    kind = "ggx"
    n_params = 2

    def __init__(self, init_alpha: float = 0.3, init_f0: float = 0.04) -> None:
        super().__init__()
        self.net = PointMLP(2)
        with torch.no_grad():   # start from a plausible dielectric: head bias at the logits
            self.net.mlp.head.bias.copy_(torch.logit(torch.tensor(
                [(init_alpha - ALPHA_MIN) / (ALPHA_MAX - ALPHA_MIN), init_f0])))

    def params(self, x: torch.Tensor) -> torch.Tensor:
        s = torch.sigmoid(self.net(x))
        return torch.stack([ALPHA_MIN + (ALPHA_MAX - ALPHA_MIN) * s[:, 0], s[:, 1]], dim=-1)

    def brdf(self, params: torch.Tensor, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
        return lobes.ggx(n, wi, wo, params[:, 0], params[:, 1])[:, None]


class LatentSpec(nn.Module):
    """Material latent MLP -> Softplus(beta=1) latent (P, 3) -> frozen prior."""

    kind = "latent"

    def __init__(self, prior: BRDFPrior) -> None:
        super().__init__()
        self.prior = prior.requires_grad_(False).eval()
        self.n_params = prior.config.latent_dim
        self.net = PointMLP(self.n_params)
        with torch.no_grad():   # start at the mean training latent
            z0 = prior.mean_latent().clamp_min(1e-3)
            self.net.mlp.head.bias.copy_(torch.log(torch.expm1(z0)))

    def params(self, x: torch.Tensor) -> torch.Tensor:
        return softplus(self.net(x), beta=1.0)

    def brdf(self, params: torch.Tensor, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
        return self.prior.evaluate(params, n, wi, wo)

    def train(self, mode: bool = True) -> "LatentSpec":
        super().train(mode)
        self.prior.eval()            # frozen: always eval
        return self


def make_spec(kind: str, prior: BRDFPrior | None = None) -> nn.Module:
    """The specular model named ``kind`` (lambert, ggx, latent; latent needs the prior)."""
    if kind == "lambert":
        return LambertSpec()
    if kind == "ggx":
        return GGXSpec()
    if kind == "latent":
        if prior is None:
            raise ValueError("the latent BRDF model needs a BRDF prior")
        return LatentSpec(prior)
    raise ValueError(f"unknown BRDF model {kind!r} ({', '.join(BRDF_KINDS)})")


class LightParam(nn.Module):
    """(L, 3) non-negative linear RGB light, row-major lat-long texels."""

    def __init__(self, n_texels: int, init: float = 1.0) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.full((n_texels, 3), float(init)))

    def forward(self) -> torch.Tensor:
        return self.value

    @torch.no_grad()
    def project(self) -> None:
        self.value.clamp_(min=0.0)
