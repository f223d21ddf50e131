"""Image metrics as NeRF / NeRFactor evaluations compute them: PSNR and SSIM on sRGB, plus
per-channel scale alignment (albedo, relighting).

Inputs are *linear* float images (H, W, 3) already composited on the dataset background (the
dataset's ``images/*.exr`` are; a prediction is rendered over the same background) and an
optional foreground mask (H, W) (the ground-truth alpha; a pixel is foreground when
mask > 0.5). Before any metric both images are clipped to [0, 1] and sRGB-encoded
(``eval_encode``), as NeRF and NeRFactor evaluate 8-bit sRGB images (data range 1).

- **PSNR** = 10 log10(1 / MSE), MSE the mean over the foreground pixels and the 3 channels
  (all pixels without a mask); +inf for identical inputs.
- **SSIM** (scikit-image ``structural_similarity``, data_range 1, ``channel_axis=-1``, the
  Wang et al. 2004 window: Gaussian sigma 1.5, 11 x 11, population covariance, as
  ``tf.image.ssim`` used by NeRF): the SSIM map is computed on the *whole* composited image
  pair (so windows at the silhouette see the shared background), then averaged over the 3
  channels and over the foreground pixels. Without a mask it is scikit-image's mean SSIM
  (the map averaged away from a 5-pixel border). NeRFactor's own code averages SSIM on luma
  instead of RGB; numbers differ slightly from RGB SSIM.
- **Alignment** (``align_per_channel``): the scale s_c = sum(p*g) / sum(p*p) per channel c,
  least squares in *linear* space over the foreground pixels of all evaluated views together,
  applied to the prediction; metrics are then reported raw and aligned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage.metrics import structural_similarity

from ltcli.errors import LtraceError
from ltcli.io.images import linear_to_srgb

SSIM_SIGMA = 1.5


def eval_encode(img: np.ndarray) -> np.ndarray:
    """Linear (H, W, 3) -> clipped to [0, 1] and sRGB-encoded, float64 (the evaluated values)."""
    return linear_to_srgb(np.clip(np.asarray(img, dtype=np.float64), 0.0, 1.0))


def _check_pair(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Validate shapes; return the boolean foreground mask (H, W)."""
    pred, gt = np.asarray(pred), np.asarray(gt)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[2] != 3:
        raise LtraceError(f"metrics need two (H,W,3) images of one shape, got {pred.shape} and {gt.shape}")
    if not (np.isfinite(pred).all() and np.isfinite(gt).all()):
        raise LtraceError("metrics: an image contains NaN or inf")
    if mask is None:
        return np.ones(pred.shape[:2], dtype=bool)
    m = np.asarray(mask)
    if m.shape != pred.shape[:2]:
        raise LtraceError(f"metrics: mask shape {m.shape} does not match image {pred.shape[:2]}")
    fg = m > 0.5
    if not fg.any():
        raise LtraceError("metrics: the mask selects no foreground pixel")
    return fg


def psnr(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR in dB of two linear (H, W, 3) images over the foreground (see module docstring)."""
    fg = _check_pair(pred, gt, mask)
    d = eval_encode(pred)[fg] - eval_encode(gt)[fg]
    mse = float(np.mean(d * d))
    return float("inf") if mse == 0.0 else float(-10.0 * np.log10(mse))


def ssim(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> float:
    """SSIM in [-1, 1] of two linear (H, W, 3) images, the map averaged over the foreground."""
    fg = _check_pair(pred, gt, mask)
    a, b = eval_encode(pred), eval_encode(gt)
    try:
        mean, smap = structural_similarity(a, b, data_range=1.0, channel_axis=-1, gaussian_weights=True,
                                           sigma=SSIM_SIGMA, use_sample_covariance=False, full=True)
    except ValueError:
        raise LtraceError(f"SSIM needs images of at least 11x11 pixels, got {a.shape[1]}x{a.shape[0]}") from None
    if mask is None:
        return float(mean)
    return float(smap.mean(axis=2)[fg].mean())


def image_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    """{"psnr": dB, "ssim": ...} of one view (see module docstring)."""
    return {"psnr": psnr(pred, gt, mask), "ssim": ssim(pred, gt, mask)}


@dataclass(frozen=True)
class Alignment:
    """Per-channel least-squares scale (3,) and the scaled predictions (float64, shapes as given)."""

    scale: np.ndarray
    aligned: list[np.ndarray]


def align_per_channel(preds: list[np.ndarray], gts: list[np.ndarray],
                      masks: list[np.ndarray | None]) -> Alignment:
    """One scale per channel over all views: s_c = sum(p_c g_c) / sum(p_c^2) on foreground pixels.

    ``preds``/``gts``: lists of linear (H, W, 3) images (views may differ in size); ``masks``:
    (H, W) or None per view. The scale minimizes sum over views and foreground pixels of
    (s_c p_c - g_c)^2 in linear space. A channel whose prediction is 0 everywhere is an error.
    """
    if not (len(preds) == len(gts) == len(masks)) or not preds:
        raise LtraceError("align_per_channel: need equally many (>= 1) predictions, ground truths and masks")
    pg = np.zeros(3)
    pp = np.zeros(3)
    for p, g, m in zip(preds, gts, masks):
        fg = _check_pair(p, g, m)
        pf, gf = np.asarray(p, np.float64)[fg], np.asarray(g, np.float64)[fg]
        pg += (pf * gf).sum(axis=0)
        pp += (pf * pf).sum(axis=0)
    if (pp <= 0).any():
        raise LtraceError(f"align_per_channel: the prediction is zero on the foreground in channel(s) "
                          f"{[int(c) for c in np.flatnonzero(pp <= 0)]}")
    scale = pg / pp
    aligned = [np.asarray(p, np.float64) * scale for p in preds]
    return Alignment(scale=scale, aligned=aligned)


def raw_and_aligned(preds: list[np.ndarray], gts: list[np.ndarray],
                    masks: list[np.ndarray | None]) -> dict[str, object]:
    """Mean PSNR/SSIM over the views, raw and after ``align_per_channel``.

    Returns {"raw": {"psnr", "ssim"}, "aligned": {"psnr", "ssim"}, "scale": [s_r, s_g, s_b],
    "per_view": [{"raw": {...}, "aligned": {...}}, ...]}. Means are arithmetic over views
    (a view with PSNR = inf makes the mean inf).
    """
    al = align_per_channel(preds, gts, masks)
    per_view = [{"raw": image_metrics(p, g, m), "aligned": image_metrics(a, g, m)}
                for p, a, g, m in zip(preds, al.aligned, gts, masks)]

    def mean(kind: str) -> dict[str, float]:
        return {k: float(np.mean([v[kind][k] for v in per_view])) for k in ("psnr", "ssim")}

    return {"raw": mean("raw"), "aligned": mean("aligned"), "scale": al.scale.tolist(), "per_view": per_view}
