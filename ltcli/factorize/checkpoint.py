"""Factors checkpoint: ``checkpoint.pt`` in a factors artifact, and its reader.

Contents: {"brdf": kind, "light_hw": [h, w], "config": FactorizeConfig dict, "state": the
Factorizer state dict (albedo net, specular net, light), "prior": None or the frozen prior's
{"config", "state", "names"} (embedded so the factors stay readable when the prior changes)}.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict
from pathlib import Path

import torch

from ltcli.errors import LtraceError
from ltcli.factorize.train import FactorizeConfig, Factorizer
from ltcli.lights import LightGrid
from ltcli.reflectance.prior import BRDFPrior, PriorConfig

CHECKPOINT_NAME = "checkpoint.pt"


def save_factors(path: Path, model: Factorizer, config: FactorizeConfig) -> None:
    """Write the checkpoint to ``path`` (a file), atomically."""
    prior = getattr(model.spec, "prior", None)
    blob = {"brdf": model.kind, "light_hw": [model.grid.h, model.grid.w], "config": config.to_dict(),
            "state": {k: v.detach().cpu() for k, v in model.state_dict().items() if not k.startswith("spec.prior.")},
            "prior": None if prior is None else {"config": asdict(prior.config), "names": prior.train_names,
                                                 "state": {k: v.detach().cpu() for k, v in prior.state_dict().items()}}}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)


def load_factors(artifact_dir: str | Path) -> Factorizer:
    """The trained Factorizer of a factors artifact folder (or a checkpoint file), eval mode, CPU."""
    p = Path(artifact_dir)
    path = p / CHECKPOINT_NAME if p.is_dir() else p
    if not path.is_file():
        raise LtraceError(f"no factors checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        prior = None
        if blob["prior"] is not None:
            prior = BRDFPrior(PriorConfig(**blob["prior"]["config"]))
            prior.train_latents = torch.zeros(len(blob["prior"]["names"]), prior.config.latent_dim)
            prior.load_state_dict(blob["prior"]["state"])
            prior.train_names = list(blob["prior"]["names"])
        h, w = blob["light_hw"]
        model = Factorizer(LightGrid(h, w), blob["brdf"], prior)
        res = model.load_state_dict(blob["state"], strict=False)   # the prior was loaded above
        bad = [k for k in res.missing_keys if not k.startswith("spec.prior.")] + list(res.unexpected_keys)
        if bad:
            raise KeyError(f"state does not match the {blob['brdf']} model: {bad[:3]}")
    except (RuntimeError, KeyError, TypeError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        raise LtraceError(f"factors checkpoint {path} is unreadable: {str(exc).splitlines()[0]}") from None
    model.requires_grad_(False)
    return model.eval()
