"""Validation PNGs and the training-curve PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltcli.io.images import linear_to_srgb, write_png


def depth_to_gray(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Depth (H, W) -> display values in [0, 1] (near bright), 0 where ``mask`` is 0."""
    if not mask.any():
        return np.zeros_like(depth)
    lo, hi = float(depth[mask > 0].min()), float(depth[mask > 0].max())
    g = 1.0 - (depth - lo) / max(hi - lo, 1e-6) * 0.8
    return np.where(mask > 0, g, 0.0)


def validation_panel(render: dict[str, np.ndarray], target: np.ndarray) -> np.ndarray:
    """One sRGB-encoded panel (H, 4W, 3): rendered RGB | target | sphere-traced normal | depth."""
    rgb = linear_to_srgb(np.clip(render["color"], 0, 1))
    tgt = linear_to_srgb(np.clip(target, 0, 1))
    nrm = np.where(render["hit_mask"][..., None] > 0, 0.5 * (render["hit_normal"] + 1.0), 0.0)
    dep = np.repeat(depth_to_gray(render["hit_depth"], render["hit_mask"])[..., None], 3, -1)
    return np.concatenate([rgb, tgt, nrm, dep], axis=1)


def save_validation_png(path: Path, render: dict[str, np.ndarray], target: np.ndarray) -> None:
    """Write :func:`validation_panel` as an 8-bit PNG."""
    write_png(path, validation_panel(render, target), srgb_encode=False)


def save_curve_png(path: Path, history: list[dict]) -> None:
    """Training loss / PSNR per step and validation PSNR vs wall time, as one PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [h for h in history if "loss" in h]
    val = [h for h in history if "val_psnr" in h]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    if train:
        ax[0].semilogy([h["step"] for h in train], [h["loss"] for h in train])
        ax[1].plot([h["step"] for h in train], [h["psnr"] for h in train], label="train batch")
    if val:
        ax[1].plot([h["step"] for h in val], [h["val_psnr"] for h in val], "o-", label="validation")
        ax[2].plot([h["wall_s"] / 60 for h in val], [h["val_psnr"] for h in val], "o-")
    ax[0].set(xlabel="step", ylabel="loss", title="loss")
    ax[1].set(xlabel="step", ylabel="PSNR (dB)", title="PSNR")
    ax[1].legend(loc="lower right")
    ax[2].set(xlabel="wall time (min)", ylabel="val PSNR (dB)", title="validation vs time")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    tmp.replace(path)
