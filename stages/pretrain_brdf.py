"""``ltrace pretrain-brdf``: train the BRDF prior and write ``brdf_prior.pt`` + ``manifest.json``.

Not a workspace artifact: the prior is shared by every scene (the shipped one lives in
``ltcli/reflectance/prior_weights/`` and is reproduced by
``ltrace pretrain-brdf --out ltcli/reflectance/prior_weights --force``).

Params: out (folder), merl (folder of MERL ``.binary`` files, or None for the analytic family
of ``ltcli.reflectance.family``), steps, samples (Rusinkiewicz samples per material per step),
seed, threads (torch intra-op threads; the shipped prior used 1), force.
Manifest: training data (material names / MERL files), loss, steps and schedule, final loss,
held-out reproduction errors (analytic family only: latent-only fit, see
``ltcli.reflectance.pretrain.reproduction_error``), wall time, torch version.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import matplotlib
import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli.errors import LtraceError
from ltcli.lights import LightGrid
from ltcli.reflectance.family import heldout_family, training_family
from ltcli.reflectance.merl import read_merl_folder
from ltcli.reflectance.prior import EPS, WEIGHTS_NAME
from ltcli.reflectance.pretrain import (PretrainConfig, analytic_target, config_dict, fit_latent, merl_target,
                                        pretrain, reproduction_error)

DEFAULTS: dict[str, Any] = {"out": "brdf-prior", "merl": None, "steps": PretrainConfig.steps,
                            "samples": PretrainConfig.samples_per_material, "seed": 0, "threads": 1, "force": False}


def _curve(path: Path, history: list[float]) -> None:
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.semilogy(history, lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("MSE in log(1 + f/0.01)")
    ax.set_title("BRDF prior training")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(params: dict) -> dict:
    """Train and write the prior; returns the manifest."""
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    out = Path(p["out"]).expanduser()
    if (out / WEIGHTS_NAME).exists() and not p["force"]:
        raise LtraceError(f"{out / WEIGHTS_NAME} exists; pass --force to overwrite it")
    if int(p["steps"]) < 1 or int(p["samples"]) < 8:
        raise LtraceError("--steps must be >= 1 and --samples >= 8")
    if p["merl"]:
        brdfs = read_merl_folder(p["merl"])
        targets, names = [merl_target(b) for b in brdfs], [b.name for b in brdfs]
        data = {"kind": "merl", "folder": str(Path(p["merl"]).resolve()), "materials": names,
                "achromatic": "mean of the RGB channels, nearest bin, bins without data dropped"}
    else:
        mats = training_family()
        targets, names = [analytic_target(m) for m in mats], [m.name for m in mats]
        data = {"kind": "analytic", "materials": names}
    cfg = PretrainConfig(steps=int(p["steps"]), samples_per_material=int(p["samples"]), seed=int(p["seed"]))
    threads = torch.get_num_threads()
    torch.set_num_threads(int(p["threads"]))
    t0 = time.perf_counter()
    try:
        with Progress(TextColumn("pretrain-brdf"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("loss {task.fields[loss]:.4f}")) as bar:
            task = bar.add_task("train", total=cfg.steps, loss=float("nan"))

            def tick(step: int, loss: float) -> None:
                bar.update(task, completed=step + 1, loss=loss)

            prior, history = pretrain(targets, names, cfg, progress=tick)
        wall = time.perf_counter() - t0
        heldout = {}
        if not p["merl"]:
            prior.requires_grad_(False)
            grid = LightGrid(16, 32)
            for m in heldout_family():
                z = fit_latent(prior, analytic_target(m))
                heldout[m.name] = {"latent": [round(v, 4) for v in z.tolist()],
                                   **{k: round(v, 4) for k, v in reproduction_error(prior, z, m, grid).items()}}
    finally:
        torch.set_num_threads(threads)
    tail = history[-min(100, len(history)):]
    manifest = {
        "training_data": data,
        "loss": f"MSE of log(1 + f/{EPS}) (f achromatic specular, 1/sr) over random Rusinkiewicz samples above "
                "the horizon, theta_h = (pi/2) u^2; auto-decoder, one softplus latent per material",
        "schedule": config_dict(cfg) | {"optimizer": "Adam, lr decays exponentially lr -> lr_final"},
        "final_loss_mean_last_100": sum(tail) / len(tail),
        "heldout_latent_fit": heldout,
        "wall_s": round(wall, 1), "threads": int(p["threads"]), "torch": torch.__version__,
        "command": f"ltrace pretrain-brdf --out {out} --steps {cfg.steps} --samples {cfg.samples_per_material} "
                   f"--seed {cfg.seed}" + (f" --merl {p['merl']}" if p["merl"] else ""),
    }
    prior.save(out, manifest)
    _curve(out / "training_curve.png", history)
    return manifest
