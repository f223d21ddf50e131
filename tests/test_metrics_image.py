"""PSNR / SSIM / per-channel alignment against closed forms."""

import numpy as np
import pytest

from ltcli.errors import LtraceError
from ltcli.io.images import srgb_to_linear
from ltcli.metrics import image as im


def _from_srgb(v: np.ndarray) -> np.ndarray:
    return srgb_to_linear(np.asarray(v, np.float64))


def test_psnr_closed_form_on_srgb_values_and_mask():
    h, w = 32, 48
    gt = _from_srgb(np.full((h, w, 3), 0.5))
    pred = _from_srgb(np.full((h, w, 3), 0.6))          # sRGB difference 0.1 -> MSE 0.01 -> 20 dB
    mask = np.zeros((h, w))
    mask[4:20, 10:30] = 1.0
    pred[~(mask > 0.5)] = 0.0                            # outside the mask: ignored
    assert im.psnr(pred, gt, mask) == pytest.approx(20.0, abs=1e-9)
    assert im.psnr(pred, gt) < 20.0                      # without a mask the outside counts
    assert im.psnr(gt, gt, mask) == float("inf")


def test_psnr_clips_before_encoding():
    gt = np.ones((8, 8, 3))
    assert im.psnr(gt * 3.0, gt) == float("inf")         # both clip to 1
    neg = np.full((8, 8, 3), -0.2)
    assert im.psnr(neg, np.zeros((8, 8, 3))) == float("inf")


def test_ssim_constant_images_closed_form():
    # Constant images: variances 0, so SSIM = (2 mx my + C1) / (mx^2 + my^2 + C1), C1 = (0.01)^2.
    a, b = 0.5, 0.6
    pred = _from_srgb(np.full((32, 32, 3), a))
    gt = _from_srgb(np.full((32, 32, 3), b))
    expect = (2 * a * b + 1e-4) / (a * a + b * b + 1e-4)
    mask = np.zeros((32, 32))
    mask[3:9, 20:30] = 1
    assert im.ssim(pred, gt) == pytest.approx(expect, abs=1e-12)
    assert im.ssim(pred, gt, mask) == pytest.approx(expect, abs=1e-12)
    assert im.ssim(gt, gt) == pytest.approx(1.0, abs=1e-12)


def test_ssim_map_is_averaged_over_the_mask_only():
    rng = np.random.default_rng(0)
    gt = rng.random((40, 60, 3))
    pred = gt.copy()
    pred[:, 30:] = rng.random((40, 30, 3))              # right half differs
    mask = np.zeros((40, 60))
    mask[:, :25] = 1                                     # the Gaussian window reaches 5 px: 25+5 = 30
    assert im.ssim(pred, gt, mask) == pytest.approx(1.0, abs=1e-12)
    mask[:, :31] = 1                                     # now windows see the difference
    assert im.ssim(pred, gt, mask) < 0.99


def test_metric_input_errors():
    a = np.zeros((16, 16, 3))
    with pytest.raises(LtraceError, match="shape"):
        im.psnr(a, np.zeros((16, 15, 3)))
    with pytest.raises(LtraceError, match="no foreground"):
        im.psnr(a, a, np.zeros((16, 16)))
    with pytest.raises(LtraceError, match="NaN"):
        im.ssim(a, np.full((16, 16, 3), np.nan))
    with pytest.raises(LtraceError, match="11x11"):
        im.ssim(np.zeros((5, 5, 3)), np.zeros((5, 5, 3)))


def test_alignment_recovers_known_scale_over_views():
    rng = np.random.default_rng(1)
    gts = [rng.random((12, 14, 3)) * 0.8, rng.random((11, 20, 3)) * 0.8]
    k = np.array([0.5, 2.0, 1.25])
    preds = [g * k for g in gts]
    masks = [rng.random((12, 14)), None]
    al = im.align_per_channel(preds, gts, masks)
    assert np.allclose(al.scale, 1.0 / k, rtol=1e-12)
    res = im.raw_and_aligned(preds, gts, masks)
    assert res["aligned"]["psnr"] > 140 and res["raw"]["psnr"] < 40   # exact up to roundoff
    assert res["aligned"]["ssim"] == pytest.approx(1.0)


def test_alignment_is_least_squares():
    rng = np.random.default_rng(2)
    gts = [rng.random((10, 10, 3)) for _ in range(3)]
    preds = [g * 0.7 + 0.05 * rng.standard_normal(g.shape) for g in gts]
    masks = [rng.random((10, 10)) for _ in range(3)]
    al = im.align_per_channel(preds, gts, masks)
    for c in range(3):
        p = np.concatenate([pr[m > 0.5][:, c] for pr, m in zip(preds, masks)])
        g = np.concatenate([gt[m > 0.5][:, c] for gt, m in zip(gts, masks)])
        s, *_ = np.linalg.lstsq(p[:, None], g, rcond=None)
        assert al.scale[c] == pytest.approx(s[0], rel=1e-10)
    with pytest.raises(LtraceError, match="zero"):
        im.align_per_channel([np.zeros((4, 4, 3))], [np.ones((4, 4, 3))], [None])
