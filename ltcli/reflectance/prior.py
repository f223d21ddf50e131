"""The learned BRDF prior (NeRFactor's BRDF MLP): achromatic specular reflectance from a
3-d material latent z and the Rusinkiewicz coordinates of (n, wi, wo).

    f_spec(z, phi_d, theta_h, theta_d) = EPS * expm1(softplus(MLP([z, PE(q)])))   (1/sr, >= 0)

q = pi * (fold_phi_d(phi_d) / (pi/2), sqrt(theta_h / (pi/2)), theta_d / (pi/2)) in [0, pi]^3:
phi_d folded by isotropy and reciprocity (so the prior is reciprocal by construction) and
theta_h square-root warped as in MERL's table (resolution near the specular peak), PE =
``ltcli.fields.encoding.frequency_encoding``. The head predicts tau(f) = log(1 + f / EPS), the
space the training loss is measured in (NeRFactor trains on log reflectance). Latents are
z = softplus(raw) >= 0, the range of the factorization's Softplus(beta=1) latent MLP.

Weights: ``prior_weights/brdf_prior.pt`` (state dict, config, the training latents) beside a
``manifest.json`` stating training data, loss and steps; produced by ``ltrace pretrain-brdf``.
"""

from __future__ import annotations

import json
import math
import pickle
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn.functional import softplus

from ltcli.errors import LtraceError
from ltcli.fields.encoding import encoded_dim, frequency_encoding
from ltcli.reflectance.mlp import SkipMLP
from ltcli.reflectance.rusink import fold_phi_d, rusinkiewicz

#: reflectance scale of the log transform tau(f) = log(1 + f / EPS), 1/sr
EPS = 0.01
SHIPPED_DIR = Path(__file__).parent / "prior_weights"
WEIGHTS_NAME = "brdf_prior.pt"


def tau(f: torch.Tensor) -> torch.Tensor:
    """Reflectance (1/sr) -> the prior's log space, log(1 + f / EPS)."""
    return torch.log1p(f / EPS)


@dataclass
class PriorConfig:
    latent_dim: int = 3
    n_freqs: int = 5
    width: int = 128
    depth: int = 4
    skip_at: int = 2


class BRDFPrior(nn.Module):
    """z (M, latent_dim) >= 0, rusink (M, 3) -> achromatic specular f (M, 1), 1/sr."""

    def __init__(self, config: PriorConfig | None = None) -> None:
        super().__init__()
        self.config = config or PriorConfig()
        c = self.config
        self.mlp = SkipMLP(c.latent_dim + encoded_dim(3, c.n_freqs), 1, c.width, c.depth, c.skip_at)
        # latents of the training materials (filled by training / loading), and their names
        self.register_buffer("train_latents", torch.zeros(0, c.latent_dim))
        self.train_names: list[str] = []

    @staticmethod
    def warp(rusink: torch.Tensor) -> torch.Tensor:
        """(phi_d, theta_h, theta_d) (..., 3) radians -> q (..., 3) in [0, pi]."""
        phi_d, theta_h, theta_d = rusink.unbind(-1)
        half = math.pi / 2
        return math.pi * torch.stack([fold_phi_d(phi_d) / half, torch.sqrt((theta_h / half).clamp(0.0, 1.0)),
                                      (theta_d / half).clamp(0.0, 1.0)], dim=-1)

    def log_value(self, z: torch.Tensor, rusink: torch.Tensor) -> torch.Tensor:
        """tau(f) (M, 1) (see module docstring)."""
        q = self.warp(rusink.to(z.dtype))
        x = torch.cat([z, frequency_encoding(q, self.config.n_freqs)], dim=-1)
        return softplus(self.mlp(x))

    def forward(self, z: torch.Tensor, rusink: torch.Tensor) -> torch.Tensor:
        return EPS * torch.expm1(self.log_value(z, rusink))

    def evaluate(self, z: torch.Tensor, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
        """f (M, 1) for unit normal / light / view directions (M, 3) in one frame; 0 below the horizon."""
        f = self(z, rusinkiewicz(n, wi, wo))
        front = ((n * wi).sum(-1) > 0) & ((n * wo).sum(-1) > 0)
        return torch.where(front[:, None], f, torch.zeros_like(f))

    def mean_latent(self) -> torch.Tensor:
        """(latent_dim,) mean of the training latents (an initialization for new materials)."""
        if self.train_latents.shape[0] == 0:
            return torch.full((self.config.latent_dim,), 0.5)
        return self.train_latents.mean(0)

    def save(self, folder: Path, manifest: dict) -> None:
        """Write ``brdf_prior.pt`` and ``manifest.json`` (with the weight file's sha256) to folder."""
        import hashlib

        folder.mkdir(parents=True, exist_ok=True)
        path = folder / WEIGHTS_NAME
        tmp = folder / (WEIGHTS_NAME + ".tmp")
        torch.save({"config": asdict(self.config), "state": {k: v.detach().cpu().float() for k, v in self.state_dict().items()},
                    "names": self.train_names}, tmp)
        tmp.replace(path)
        manifest = dict(manifest, weights=WEIGHTS_NAME, sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
                        bytes=path.stat().st_size, config=asdict(self.config))
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")

    @staticmethod
    def load(folder: Path | None = None) -> "BRDFPrior":
        """Load a prior folder (default: the shipped weights); frozen (requires_grad False), eval mode."""
        folder = Path(folder) if folder is not None else SHIPPED_DIR
        path = folder / WEIGHTS_NAME
        if not path.is_file():
            raise LtraceError(f"no BRDF prior at {folder} (expected {WEIGHTS_NAME}; train one with "
                              "`ltrace pretrain-brdf --out DIR`)")
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            prior = BRDFPrior(PriorConfig(**blob["config"]))
            prior.train_latents = torch.zeros(len(blob["names"]), prior.config.latent_dim)
            prior.load_state_dict(blob["state"])
        except (RuntimeError, KeyError, TypeError, ValueError, EOFError, pickle.UnpicklingError) as exc:
            raise LtraceError(f"BRDF prior {path} is unreadable or of another architecture: "
                              f"{str(exc).splitlines()[0]}") from None
        prior.train_names = list(blob["names"])
        prior.requires_grad_(False)
        return prior.eval()
