"""Factorization losses: sRGB reconstruction, jitter smoothness, light total variation."""

from __future__ import annotations

import torch

from ltcli.io.images import SRGB_ENCODE_THRESHOLD, SRGB_GAMMA, SRGB_LINEAR_SLOPE, SRGB_OFFSET


def linear_to_srgb_t(x: torch.Tensor) -> torch.Tensor:
    """Torch twin of ``ltcli.io.images.linear_to_srgb`` (same IEC 61966-2-1 constants) for x >= 0,
    differentiable; values below 0 are treated as 0."""
    x = x.clamp_min(0.0)
    lin = SRGB_LINEAR_SLOPE * x
    enc = (1.0 + SRGB_OFFSET) * x.clamp_min(SRGB_ENCODE_THRESHOLD) ** (1.0 / SRGB_GAMMA) - SRGB_OFFSET
    return torch.where(x <= SRGB_ENCODE_THRESHOLD, lin, enc)


def rgb_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE in sRGB of linear (P, 3) radiances, both clipped to [0, 1] first (NeRFactor)."""
    return ((linear_to_srgb_t(pred.clamp(0.0, 1.0)) - linear_to_srgb_t(target.clamp(0.0, 1.0))) ** 2).mean()


def smooth_loss(a: torch.Tensor, a_jitter: torch.Tensor) -> torch.Tensor:
    """Mean L1 difference of a quantity at x and at the jittered x + sigma * eps (NeRFactor's
    ``smooth_use_l1``); 0 for a quantity with no channels."""
    if a.shape[-1] == 0:
        return a.new_zeros(())
    return (a - a_jitter).abs().mean()


def light_tv(light: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Total variation of an (h*w, 3) lat-long light: the sum of absolute differences between
    vertical neighbours and horizontal neighbours, wrapping around in azimuth (the sum, as
    ``tf.image.total_variation`` in NeRFactor, whose weight 5e-6 is sized for it)."""
    img = light.view(h, w, 3)
    dv = (img[1:] - img[:-1]).abs().sum()
    dh = (img - torch.roll(img, 1, dims=1)).abs().sum()
    return dv + dh
