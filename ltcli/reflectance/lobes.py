"""Analytic BRDF lobes, in 1/sr, evaluated from unit directions.

Every lobe takes the unit normal ``n``, the direction toward the light ``wi`` and toward the
viewer ``wo`` (each (..., 3), one frame, broadcastable) and returns f (...,) >= 0, zero when
either direction is below the surface (n.wi <= 0 or n.wo <= 0). Parameters are tensors
broadcastable to (...,) or floats. All lobes are reciprocal, f(wi, wo) = f(wo, wi).

- ``lambert(albedo)``: albedo / pi.
- ``ggx``: Trowbridge-Reitz / GGX microfacet lobe D F G / (4 cos_i cos_o), with ``alpha`` the
  GGX width (alpha = "roughness" here; 0.02 is a near-mirror, 1 is very rough), the Smith
  height-correlated masking-shadowing G2 = 1 / (1 + Lambda(wi) + Lambda(wo)), and either
  Schlick's Fresnel with normal-incidence reflectance ``f0`` or the exact unpolarized
  dielectric Fresnel of the index of refraction implied by ``f0`` (eta = (1+sqrt f0)/(1-sqrt f0)).
- ``retro``: a retro-reflective lobe k (p+1)/(2 pi) max(0, wi.wo)^p, peaked at wi = wo.
- ``sheen``: Estevez-Kulla "Charlie" sheen distribution with the Neubelt-Pettineo visibility,
  k D_c(theta_h) / (4 (cos_i + cos_o - cos_i cos_o)), strong at grazing angles (cloth-like).
  Its directional albedo is <= 0.8 k for r in [0.3, 1] (measured by quadrature in the tests);
  below r = 0.3 it exceeds k at grazing view (1.15 k at r = 0.1), so keep r >= 0.3.
"""

from __future__ import annotations

import math
from typing import Literal

import torch

Tensorish = torch.Tensor | float
FresnelKind = Literal["schlick", "dielectric"]


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _half(wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
    h = wi + wo
    return h / h.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _front(cos_i: torch.Tensor, cos_o: torch.Tensor) -> torch.Tensor:
    return (cos_i > 0) & (cos_o > 0)


def ggx_d(cos_h: torch.Tensor, alpha: Tensorish) -> torch.Tensor:
    """GGX normal distribution D(h), 1/sr, normalized so that int D(h) (n.h) dw_h = 1."""
    a2 = torch.as_tensor(alpha, dtype=cos_h.dtype, device=cos_h.device) ** 2
    c2 = cos_h.clamp(0.0, 1.0) ** 2
    denom = c2 * (a2 - 1.0) + 1.0
    return torch.where(cos_h > 0, a2 / (math.pi * denom * denom), torch.zeros_like(cos_h))


def smith_lambda(cos_t: torch.Tensor, alpha: Tensorish) -> torch.Tensor:
    """Smith Lambda for GGX: (-1 + sqrt(1 + alpha^2 tan^2 theta)) / 2 (cos_t > 0)."""
    a2 = torch.as_tensor(alpha, dtype=cos_t.dtype, device=cos_t.device) ** 2
    c2 = cos_t.clamp_min(1e-12) ** 2
    tan2 = (1.0 - c2).clamp_min(0.0) / c2
    return 0.5 * (torch.sqrt(1.0 + a2 * tan2) - 1.0)


def smith_g2(cos_i: torch.Tensor, cos_o: torch.Tensor, alpha: Tensorish) -> torch.Tensor:
    """Height-correlated Smith masking-shadowing for GGX (Heitz 2014), in [0, 1]."""
    return 1.0 / (1.0 + smith_lambda(cos_i, alpha) + smith_lambda(cos_o, alpha))


def fresnel_schlick(cos_d: torch.Tensor, f0: Tensorish) -> torch.Tensor:
    """Schlick: f0 + (1 - f0) (1 - cos)^5, cos = h.wi."""
    f0 = torch.as_tensor(f0, dtype=cos_d.dtype, device=cos_d.device)
    return f0 + (1.0 - f0) * (1.0 - cos_d.clamp(0.0, 1.0)) ** 5


def f0_to_eta(f0: Tensorish) -> torch.Tensor:
    """Index of refraction with normal-incidence reflectance f0 in [0, 1): (1+sqrt f0)/(1-sqrt f0)."""
    s = torch.sqrt(torch.as_tensor(f0, dtype=torch.float64).clamp(0.0, 0.999999))
    return (1.0 + s) / (1.0 - s)


def fresnel_dielectric(cos_d: torch.Tensor, eta: Tensorish) -> torch.Tensor:
    """Exact unpolarized Fresnel reflectance from outside a dielectric of index ``eta`` >= 1."""
    eta = torch.as_tensor(eta, dtype=cos_d.dtype, device=cos_d.device)
    c = cos_d.clamp(0.0, 1.0)
    g = torch.sqrt((eta * eta - 1.0 + c * c).clamp_min(0.0))
    a = (g - c) / (g + c).clamp_min(1e-12)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return 0.5 * a * a * (1.0 + b * b)


def lambert(n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor, albedo: Tensorish = 1.0) -> torch.Tensor:
    """albedo / pi above the surface (both directions front-facing), else 0."""
    ci, co = _dot(n, wi), _dot(n, wo)
    val = torch.as_tensor(albedo, dtype=ci.dtype, device=ci.device) / math.pi
    return torch.where(_front(ci, co), val * torch.ones_like(ci), torch.zeros_like(ci))


def ggx(n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor, alpha: Tensorish, f0: Tensorish,
        fresnel: FresnelKind = "schlick") -> torch.Tensor:
    """GGX microfacet specular lobe D F G2 / (4 cos_i cos_o), 1/sr (see module docstring)."""
    ci, co = _dot(n, wi), _dot(n, wo)
    h = _half(wi, wo)
    ch, cd = _dot(n, h), _dot(h, wi)
    if fresnel == "schlick":
        f = fresnel_schlick(cd, f0)
    elif fresnel == "dielectric":
        f = fresnel_dielectric(cd, f0_to_eta(f0).to(cd.dtype))
    else:
        raise ValueError(f"unknown Fresnel {fresnel!r} (schlick, dielectric)")
    spec = ggx_d(ch, alpha) * f * smith_g2(ci, co, alpha) / (4.0 * ci.clamp_min(1e-12) * co.clamp_min(1e-12))
    return torch.where(_front(ci, co), spec, torch.zeros_like(spec))


def retro(n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor, k: Tensorish, p: Tensorish) -> torch.Tensor:
    """Retro-reflective lobe k (p+1)/(2 pi) max(0, wi.wo)^p; directional albedo <= k."""
    ci, co = _dot(n, wi), _dot(n, wo)
    c = _dot(wi, wo).clamp_min(0.0)
    p = torch.as_tensor(p, dtype=ci.dtype, device=ci.device)
    val = torch.as_tensor(k, dtype=ci.dtype, device=ci.device) * (p + 1.0) / (2.0 * math.pi) * c ** p
    return torch.where(_front(ci, co), val, torch.zeros_like(val))


def sheen(n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor, k: Tensorish, r: Tensorish) -> torch.Tensor:
    """Charlie sheen k D_c / (4 (ci + co - ci co)), D_c = (2 + 1/r) sin(theta_h)^(1/r) / (2 pi)."""
    ci, co = _dot(n, wi), _dot(n, wo)
    h = _half(wi, wo)
    sh = (1.0 - _dot(n, h).clamp(-1.0, 1.0) ** 2).clamp_min(0.0).sqrt()
    inv_r = 1.0 / torch.as_tensor(r, dtype=ci.dtype, device=ci.device)
    d = (2.0 + inv_r) * sh ** inv_r / (2.0 * math.pi)
    ci_, co_ = ci.clamp_min(0.0), co.clamp_min(0.0)
    vis = 1.0 / (4.0 * (ci_ + co_ - ci_ * co_)).clamp_min(1e-12)
    val = torch.as_tensor(k, dtype=ci.dtype, device=ci.device) * d * vis
    return torch.where(_front(ci, co), val, torch.zeros_like(val))
