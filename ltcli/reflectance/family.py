"""Analytic material families that stand in for MERL when training the BRDF prior.

A material is an achromatic *specular* reflectance f(n, wi, wo) in 1/sr (the diffuse part is
the factorization's albedo / pi). The training family spans GGX widths 0.02 - 1 (log-spaced)
at dielectric specular levels f0 = 0.02 / 0.04 / 0.08 (exact dielectric Fresnel) and
metal-like levels f0 = 0.3 / 0.7 (Schlick), retro-reflective lobes (exponent 4 - 64) and sheen
lobes (r = 0.3 - 1), and "none" (f = 0, a matte surface). Held-out materials sit between the
training ones and are used only to test the prior.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ltcli.reflectance import lobes


@dataclass(frozen=True)
class AnalyticMaterial:
    """kind: 'ggx' (alpha, f0, fresnel), 'retro' (k, p), 'sheen' (k, r) or 'none'."""

    kind: str
    params: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        inner = ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.params.items())
        return f"{self.kind}({inner})"

    def __call__(self, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
        p = self.params
        if self.kind == "ggx":
            return lobes.ggx(n, wi, wo, p["alpha"], p["f0"], fresnel=p["fresnel"])
        if self.kind == "retro":
            return lobes.retro(n, wi, wo, p["k"], p["p"])
        if self.kind == "sheen":
            return lobes.sheen(n, wi, wo, p["k"], p["r"])
        if self.kind == "none":
            return torch.zeros(torch.broadcast_shapes(n.shape, wi.shape, wo.shape)[:-1], dtype=wi.dtype)
        raise ValueError(f"unknown material kind {self.kind!r}")


def training_family() -> list[AnalyticMaterial]:
    """The 58 training materials (see module docstring)."""
    mats = []
    for alpha in np.geomspace(0.02, 1.0, 9):
        for f0, fresnel in ((0.02, "dielectric"), (0.04, "dielectric"), (0.08, "dielectric"),
                            (0.3, "schlick"), (0.7, "schlick")):
            mats.append(AnalyticMaterial("ggx", {"alpha": round(float(alpha), 4), "f0": f0, "fresnel": fresnel}))
    for k in (0.3, 0.8):
        mats += [AnalyticMaterial("retro", {"k": k, "p": p}) for p in (4.0, 16.0, 64.0)]
        mats += [AnalyticMaterial("sheen", {"k": k, "r": r}) for r in (0.3, 0.6, 1.0)]
    mats.append(AnalyticMaterial("none"))
    return mats


def heldout_family() -> list[AnalyticMaterial]:
    """Materials between the training ones (never trained on)."""
    return [AnalyticMaterial("ggx", {"alpha": 0.13, "f0": 0.05, "fresnel": "dielectric"}),
            AnalyticMaterial("ggx", {"alpha": 0.45, "f0": 0.5, "fresnel": "schlick"}),
            AnalyticMaterial("ggx", {"alpha": 0.04, "f0": 0.04, "fresnel": "dielectric"}),
            AnalyticMaterial("retro", {"k": 0.5, "p": 10.0}),
            AnalyticMaterial("sheen", {"k": 0.5, "r": 0.45})]
