"""Score image sets with ``ltcli.metrics`` and turn the numbers into records.

Inputs are linear (H, W, 3) images composited on the dataset background (``composite``), with
the ground-truth coverage (H, W) as the foreground mask (pixel counted where alpha > 0.5): PSNR
and SSIM follow ``ltcli.metrics.image`` (clipped, sRGB-encoded), LPIPS ``ltcli.metrics.lpips``
(whole image; None with the reason when its weights are not on this machine). A set's value is
the arithmetic mean over its images, as the supplementary's tables are.

Alignment (``*_aligned`` tables): one least-squares scale per RGB channel, in linear space, over
the foreground pixels of all images of the set together (``metrics.image.align_per_channel``):
for albedo all evaluated views; for relighting all views of one probe (each probe its own
scale; the all-probes table averages the per-probe aligned images). The scales go into the
record's note.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ltcli.evaluation.records import Record
from ltcli.metrics import image as im
from ltcli.metrics.lpips import lpips_distance, load_lpips


def composite(rgb: np.ndarray, alpha: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Linear (H, W, 3) over a background colour (3,) with coverage (H, W) in [0, 1]."""
    a = np.clip(np.asarray(alpha, np.float64), 0.0, 1.0)[..., None]
    return a * np.asarray(rgb, np.float64) + (1.0 - a) * np.asarray(background, np.float64)


def per_image_metrics(preds: Sequence[np.ndarray], gts: Sequence[np.ndarray], masks: Sequence[np.ndarray | None],
                      lpips_net: str | None = "alex") -> tuple[list[dict[str, float | None]], str]:
    """Per image {"psnr", "ssim", "lpips"} and the reason LPIPS is None ("" when it was computed).

    ``lpips_net`` None skips LPIPS ("not requested")."""
    if lpips_net is None:
        have, reason = False, "not requested"
    else:
        model, reason = load_lpips(lpips_net)
        have = model is not None
    out: list[dict[str, float | None]] = []
    for p, g, m in zip(preds, gts, masks, strict=True):
        rec: dict[str, float | None] = dict(im.image_metrics(p, g, m))
        rec["lpips"] = lpips_distance(p, g, net=lpips_net) if have and lpips_net else None
        out.append(rec)
    return out, reason


def mean_records(scene: str, method: str, table: str, per_image: list[dict[str, float | None]],
                 lpips_reason: str = "", note: str = "") -> list[Record]:
    """Records of the per-metric mean over images (None stays None, with the LPIPS reason)."""
    recs = []
    for metric in ("psnr", "ssim", "lpips"):
        vals = [r[metric] for r in per_image]
        if any(v is None for v in vals):
            recs.append(Record(scene, method, table, metric, None, f"n/a: {lpips_reason}", len(vals)))
        else:
            recs.append(Record(scene, method, table, metric, float(np.mean(vals)), note, len(vals)))
    return recs


def image_set_records(scene: str, method: str, table: str, preds: Sequence[np.ndarray], gts: Sequence[np.ndarray],
                      masks: Sequence[np.ndarray | None], lpips_net: str | None = "alex") -> list[Record]:
    """PSNR / SSIM / LPIPS means of one image set (e.g. novel views) as records of ``table``."""
    per, reason = per_image_metrics(preds, gts, masks, lpips_net)
    return mean_records(scene, method, table, per, reason)


def _scale_note(scale: np.ndarray) -> str:
    return "scale=(" + ", ".join(f"{s:.4g}" for s in scale) + ")"


def raw_aligned_records(scene: str, method: str, base: str, preds: Sequence[np.ndarray],
                        gts: Sequence[np.ndarray], masks: Sequence[np.ndarray | None],
                        lpips_net: str | None = "alex") -> tuple[list[Record], list[np.ndarray]]:
    """Records of ``<base>_raw`` and ``<base>_aligned`` for one set, and the aligned images."""
    al = im.align_per_channel(list(preds), list(gts), list(masks))
    raw = image_set_records(scene, method, f"{base}_raw", preds, gts, masks, lpips_net)
    per, reason = per_image_metrics(al.aligned, gts, masks, lpips_net)
    aligned = mean_records(scene, method, f"{base}_aligned", per, reason, _scale_note(al.scale))
    return raw + aligned, al.aligned


def relight_records(scene: str, method: str, by_probe: dict[str, tuple[list[np.ndarray], list[np.ndarray],
                                                                        list[np.ndarray | None]]],
                    lpips_net: str | None = "alex") -> list[Record]:
    """Per-probe ``relight_{raw,aligned}:<probe>`` and all-probe ``relight_{raw,aligned}`` records.

    ``by_probe[probe] = (preds, gts, masks)`` over the evaluated views; each probe is aligned on
    its own; the all-probe values are means over every (view, probe) image."""
    recs: list[Record] = []
    raw_all: list[dict[str, float | None]] = []
    al_all: list[dict[str, float | None]] = []
    reason = ""
    for probe, (preds, gts, masks) in by_probe.items():
        al = im.align_per_channel(list(preds), list(gts), list(masks))
        raw, reason = per_image_metrics(preds, gts, masks, lpips_net)
        ali, _ = per_image_metrics(al.aligned, gts, masks, lpips_net)
        recs += mean_records(scene, method, f"relight_raw:{probe}", raw, reason)
        recs += mean_records(scene, method, f"relight_aligned:{probe}", ali, reason, _scale_note(al.scale))
        raw_all += raw
        al_all += ali
    if by_probe:
        recs += mean_records(scene, method, "relight_raw", raw_all, reason, f"{len(by_probe)} probes")
        recs += mean_records(scene, method, "relight_aligned", al_all, reason, f"{len(by_probe)} probes")
    return recs
