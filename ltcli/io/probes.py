"""Lat-long light probes: read (EXR or Radiance .hdr), validate, resample, rotate.

A probe is linear float32 (H, W, 3) with W = 2H (lat-long), in the orientation of
``ltcli/lights.py`` (+Z up, row 0 = zenith, the image centre faces +X, u = 0.25 faces +Y):
the Blender / Poly Haven convention, so a downloaded HDRI lights a scene here as it does in
Blender.

Resampling (``resample_probe``), three filters:

- ``"sphere"`` (default): exact area resampling *on the sphere*. Each output texel is the
  solid-angle-weighted mean of the input radiance over the texel's footprint (columns by
  overlap in azimuth, rows by overlap in cos(theta)), so the integral sum(L * Omega) with
  ``lights.texel_solid_angles`` is preserved exactly at any sizes, up or down, including a
  one-texel sun. This is what the relighting integral needs.
- ``"box"``: exact area resampling in *image* space (overlap in u and v): the image mean is
  preserved at any sizes, and when the sizes divide, each output texel is the exact block mean
  (equal to OIIO ``resize(filtername="box")`` in that case). OIIO's box is not used because at
  sizes that do not divide it is not energy-preserving: a single hot texel of a 60 x 120 probe
  resized to 16 x 32 comes out with 1.76x the true mean (measured, OIIO 3.2).
  "box" ignores the sin(theta) variation inside a band of rows, so it misses the probe's
  total power sum(L * Omega): on the Blender probes (1024 x 512 -> 32 x 16) by -2.4 %
  (interior), -1.1 % (city), under 0.5 % for the other six; "sphere" is exact (1e-6).
- ``"nerfactor"``: OIIO ``triangle`` filter, which reproduces NeRFactor's
  ``tf.image.resize(method="bilinear", antialias=True)`` (a tent one output texel wide).
  It blurs peaks (city.exr's sun: 120 with "box", 65 with the tent) and is not exactly
  energy-preserving; use it only to compare with numbers computed on NeRFactor's probes.

What NeRFactor's 16 x 32 probes are (``nerfactor_16x32/*.hdr``, measured against Blender's
1024 x 512 ``blender_studiolights/*.exr`` in tests/test_io_probes.py): the same panoramas in
the same orientation (best correlation at zero azimuth shift, no flip), downsampled with the
tent filter above: per-pixel correlation with our "nerfactor" resampling is 0.9996 (city),
0.9998-1.0000 (courtyard, forest, sunset), 0.9985 (sunrise), 0.993 (night), 0.986 (interior),
0.975 (studio); with the "box" resampling only 0.76-0.99, because the tent halves the suns.
Several probes also carry a *global* scale relative to the Blender EXRs: the ratio of means
(.hdr / .exr) is 0.70 for forest, 0.47 for studio, 1.10 interior, 1.14 night, 1.06 sunrise,
within 2 % for city, courtyard and sunset (why is unknown: perhaps an older export of the
panoramas). So the 16 x 32 lights NeRFactor relights with are not an area-downsample of the
EXRs Blender ships now. To compare with NeRFactor's numbers use the .hdr probes as they are
(or align per channel); to relight against our own Mitsuba ground truth rendered from an EXR,
resample that same EXR with "sphere".

Negative texels (lossy DWAB compression leaves values down to about -2e-3) are clamped to 0
and counted in a ``ProbeReport``; NaN/inf, a non-2:1 aspect and empty images are errors.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from scipy import sparse

from ltcli.errors import LtraceError
from ltcli.io import images

FILTERS = ("sphere", "box", "nerfactor")


class ProbeError(LtraceError):
    """A light probe that cannot be used (one-line message naming the file and the problem)."""


@dataclass(frozen=True)
class ProbeReport:
    """What validation did to a probe: ``negatives_clamped`` texel channels set to 0
    (``min_value`` is the most negative one before clamping, 0.0 when none)."""

    negatives_clamped: int
    min_value: float


def _clamp_negatives(img: np.ndarray) -> tuple[np.ndarray, ProbeReport]:
    neg = img < 0
    n = int(neg.sum())
    lo = float(img.min()) if n else 0.0
    return (np.where(neg, np.float32(0), img) if n else img), ProbeReport(n, lo)


def validate_probe(img: np.ndarray, what: str = "probe") -> tuple[np.ndarray, ProbeReport]:
    """Check a lat-long probe array and return it as float32 (H, W, 3) with negatives clamped.

    Accepts (H, W, 3) or (H, W, 4) (alpha dropped). Raises ProbeError for an empty image, a
    width that is not exactly twice the height, or non-finite values.
    """
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ProbeError(f"{what}: expected an (H,W,3) RGB lat-long image, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ProbeError(f"{what}: image is empty")
    h, w = a.shape[:2]
    if w != 2 * h:
        raise ProbeError(f"{what}: a lat-long probe must be 2:1 (width = 2 x height), got {w}x{h}")
    a = np.ascontiguousarray(a[:, :, :3], dtype=np.float32)
    bad = ~np.isfinite(a)
    if bad.any():
        raise ProbeError(f"{what}: {int(bad.sum())} texel values are NaN or inf")
    return _clamp_negatives(a)


def read_probe_report(path: str | os.PathLike) -> tuple[np.ndarray, ProbeReport]:
    """Read and validate a lat-long probe (EXR or .hdr): (linear float32 (H, W, 3), report)."""
    p = Path(path)
    if p.suffix.lower() not in (".exr", ".hdr"):
        raise ProbeError(f"light probe {p}: expected an .exr or .hdr file")
    return validate_probe(images.read_linear(p), what=f"light probe {p}")


def read_probe(path: str | os.PathLike) -> np.ndarray:
    """Read and validate a lat-long probe: linear float32 (H, W, 3) (see ``read_probe_report``)."""
    return read_probe_report(path)[0]


def _overlap_matrix(edges_in: np.ndarray, edges_out: np.ndarray) -> sparse.csr_matrix:
    """(n_out, n_in) weights: overlap length of input cell i with output cell o, divided by the
    output cell's length. Edges are increasing 1-D arrays (n_in + 1, n_out + 1) on one axis."""
    rows, cols, vals = [], [], []
    for o in range(len(edges_out) - 1):
        a, b = edges_out[o], edges_out[o + 1]
        i0 = max(int(np.searchsorted(edges_in, a, side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(edges_in, b, side="left")), len(edges_in) - 1)
        lo = np.maximum(edges_in[i0:i1], a)
        hi = np.minimum(edges_in[i0 + 1:i1 + 1], b)
        ov = np.clip(hi - lo, 0.0, None)
        keep = ov > 0
        rows.append(np.full(int(keep.sum()), o))
        cols.append(np.arange(i0, i1)[keep])
        vals.append(ov[keep] / (b - a))
    return sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(len(edges_out) - 1, len(edges_in) - 1))


def _row_edges(n: int, sphere: bool) -> np.ndarray:
    """Row edges as an increasing measure: v in [0, 1] (image), or 1 - cos(theta) in [0, 2]."""
    v = np.arange(n + 1) / n
    return 1.0 - np.cos(np.pi * v) if sphere else v


def resample_probe_report(img: np.ndarray, h: int, w: int, *, filter: str = "sphere"
                          ) -> tuple[np.ndarray, ProbeReport]:
    """Resample a validated lat-long probe (H, W, 3) to (h, w, 3) float32; see the module
    docstring for the filters. Negative input texels are clamped to 0 and counted first."""
    if filter not in FILTERS:
        raise ProbeError(f"unknown probe filter {filter!r} (one of {', '.join(FILTERS)})")
    if h < 1 or w != 2 * h:
        raise ProbeError(f"a lat-long probe must be resampled to 2:1 sizes (w = 2h >= 2), got {w}x{h}")
    src, report = validate_probe(img)
    H, W, C = src.shape
    if filter == "nerfactor":
        buf = oiio.ImageBufAlgo.resize(oiio.ImageBuf(src), filtername="triangle",
                                       roi=oiio.ROI(0, w, 0, h, 0, 1, 0, C))
        out = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(h, w, C)
        return np.maximum(out, 0.0), report
    rows = _overlap_matrix(_row_edges(H, filter == "sphere"), _row_edges(h, filter == "sphere"))
    cols = _overlap_matrix(np.arange(W + 1) / W, np.arange(w + 1) / w)
    tmp = rows @ src.astype(np.float64).reshape(H, W * C)                 # (h, W*C)
    tmp = tmp.reshape(h, W, C).transpose(1, 0, 2).reshape(W, h * C)       # (W, h*C)
    out = (cols @ tmp).reshape(w, h, C).transpose(1, 0, 2)                # (h, w, C)
    return np.ascontiguousarray(out, dtype=np.float32), report


def resample_probe(img: np.ndarray, h: int, w: int, *, filter: str = "sphere") -> np.ndarray:
    """Resample a lat-long probe to (h, w, 3) float32 (see ``resample_probe_report``)."""
    return resample_probe_report(img, h, w, filter=filter)[0]


def rotate_probe(img: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate a lat-long probe (H, W, C) about the up axis (+Z) by ``degrees`` (right-handed).

    Content that faced azimuth phi faces phi + degrees afterwards: +90 moves what faced +X to
    +Y. In ``lights.py`` phi = 2*pi*(0.5 - u), so columns shift by -degrees/360 * W. Fractional
    shifts interpolate linearly between neighbouring columns (periodically), which is the exact
    area resampling of the shifted piecewise-constant probe: every row's sum is preserved.
    """
    a = np.asarray(img, dtype=np.float32)
    if a.ndim != 3:
        raise ProbeError(f"rotate_probe: expected an (H,W,C) image, got shape {a.shape}")
    if not np.isfinite(degrees):
        raise ProbeError(f"rotate_probe: rotation must be finite, got {degrees}")
    W = a.shape[1]
    shift = (-float(degrees) / 360.0 * W) % W              # columns to move right, in [0, W)
    k = int(np.floor(shift))
    f = shift - k
    out = np.roll(a, k, axis=1)
    if f > 0:
        out = (1.0 - f) * out + f * np.roll(out, 1, axis=1)
    return out.astype(np.float32)
