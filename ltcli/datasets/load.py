"""Decoding a source view's pixels into ltrace's conventions.

Colour: PNG/JPEG are sRGB-encoded and linearized; EXR is linear as stored. When the source has
alpha, straight (non-premultiplied) colour is composited *in linear space* on the background:
rgb = a * c + (1 - a) * bg. Coverage (the artifact's A channel): the image's alpha, else the
mask file's channel mean, else ones. Downscaling by an integer N averages N x N blocks (in linear
space, after compositing), cropping the W mod N and H mod N remainders at the right and bottom,
to match ``Camera.scaled(1/N)``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from ltcli.cameras import Camera
from ltcli.io.images import read_image, srgb_to_linear, write_png
from ltcli.datasets.source import SourceView
from ltcli.errors import LtraceError


INTEGER_FORMATS = (".png", ".jpg", ".jpeg")


@lru_cache(maxsize=1)
def _decode_lut() -> np.ndarray:
    """srgb_to_linear of every 16-bit code k/65535 (8-bit codes k/255 are codes 257 k)."""
    return srgb_to_linear(np.arange(65536, dtype=np.float64) / 65535.0).astype(np.float32)


@lru_cache(maxsize=1)
def _encode_thresholds() -> np.ndarray:
    """Linear values where round(255 * linear_to_srgb(x)) steps from k to k + 1, (255,)."""
    return srgb_to_linear((np.arange(255, dtype=np.float64) + 0.5) / 255.0)


def decode_srgb(encoded: np.ndarray) -> np.ndarray:
    """8/16-bit sRGB-encoded values in [0,1] (exact multiples of 1/255 or 1/65535) -> linear,
    float32, by table lookup of ``ltcli.io.images.srgb_to_linear`` (same values, ~20x faster)."""
    return _decode_lut()[np.rint(np.clip(encoded, 0.0, 1.0) * 65535.0).astype(np.int32)]


PREVIEW_MAX_SIDE = 1024


def write_preview(path: Path, linear: np.ndarray, max_side: int = PREVIEW_MAX_SIDE) -> None:
    """8-bit sRGB PNG preview of linear (H,W,3|4) (alpha kept linear): block-averaged by the
    smallest integer factor that brings the long side to <= max_side (previews are for a glance;
    the EXR beside it holds every pixel), then the same codes ``ltcli.io.images.write_png``
    computes, found by bisection on the curve's step points."""
    n = -(-max(linear.shape[:2]) // max_side)
    img = block_mean(np.asarray(linear, np.float32), n).copy()
    color = img[..., :3]
    img[..., :3] = np.searchsorted(_encode_thresholds(), color, side="right") / 255.0
    write_png(path, img, srgb_encode=False)


def block_mean(img: np.ndarray, n: int) -> np.ndarray:
    """Average n x n blocks of (H,W[,C]) -> (H//n, W//n[,C]), remainder cropped."""
    if n == 1:
        return img
    h, w = img.shape[0] // n * n, img.shape[1] // n * n
    x = img[:h, :w]
    return x.reshape(h // n, n, w // n, n, *x.shape[2:]).mean(axis=(1, 3)).astype(np.float32)


def shrink_to(img: np.ndarray, cam: Camera, max_side: int | None) -> tuple[np.ndarray, Camera]:
    """``img`` (H, W[, C]) at ``cam``'s size, block-averaged by the smallest integer N that brings
    its longer side to at most ``max_side`` (None: N = 1), and ``cam`` scaled with it."""
    n = 1 if max_side is None else max(1, int(np.ceil(max(cam.width, cam.height) / max_side)))
    return (block_mean(img, n), cam.scaled(1.0 / n)) if n > 1 else (img, cam)


def _linear_rgba(path: Path, expect: tuple[int, int] | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(rgb (H,W,3) linear straight colour, alpha (H,W) or None) of one file; size checked
    against expect = (width, height)."""
    img = read_image(path)
    if path.suffix.lower() in INTEGER_FORMATS:
        img = img.copy()
        img[..., : 3 if img.shape[2] >= 3 else 1] = decode_srgb(img[..., : 3 if img.shape[2] >= 3 else 1])
    h, w, c = img.shape
    if expect is not None and (w, h) != expect:
        raise LtraceError(f"{path}: image is {w}x{h}, expected {expect[0]}x{expect[1]} like the camera says")
    if c not in (1, 2, 3, 4):
        raise LtraceError(f"{path}: image has {c} channels, expected 1 to 4")
    rgb = img[..., :3] if c >= 3 else np.repeat(img[..., :1], 3, axis=-1)
    alpha = img[..., -1] if c in (2, 4) else None
    return rgb, alpha


def load_view(view: SourceView, camera: Camera, background: np.ndarray, downscale: int = 1) -> np.ndarray:
    """The view's image as linear RGBA (H,W,4) float32 at the downscaled size of ``camera``
    (``camera`` is the source-resolution camera). A = coverage in [0,1]."""
    size = (camera.width, camera.height)
    rgb, alpha = _linear_rgba(view.image, size)
    if alpha is not None:
        rgb = alpha[..., None] * rgb + (1.0 - alpha[..., None]) * background
    elif view.mask is not None:
        m = read_image(view.mask)
        if (m.shape[1], m.shape[0]) != size:
            raise LtraceError(f"{view.mask}: mask is {m.shape[1]}x{m.shape[0]}, image is {size[0]}x{size[1]}")
        alpha = m[..., :3].mean(axis=-1) if m.shape[2] >= 3 else m[..., 0]
    else:
        alpha = np.ones(rgb.shape[:2], np.float32)
    rgba = np.concatenate([rgb, alpha[..., None]], axis=-1).astype(np.float32)
    return block_mean(rgba, downscale)


def load_gt(view: SourceView, kind: str, camera: Camera, downscale: int = 1) -> np.ndarray:
    """A ground-truth map at the downscaled size: "albedo" -> (H,W,3) linear; "normal" ->
    (H,W,3) unit world-space normals (zero where the source has none); "depth" -> (H,W,1)
    z-depth in source units (the caller rescales it)."""
    path = view.gt[kind]
    img = read_image(path)
    if (img.shape[1], img.shape[0]) != (camera.width, camera.height):
        raise LtraceError(f"{path}: {kind} map is {img.shape[1]}x{img.shape[0]}, expected {camera.width}x{camera.height}")
    exr = path.suffix.lower() == ".exr"
    if kind == "albedo":
        out = img[..., :3] if exr else decode_srgb(img[..., :3])
    elif kind == "normal":
        n = img[..., :3] if exr else img[..., :3] * 2.0 - 1.0
        out = block_mean(n, downscale)
        norm = np.linalg.norm(out, axis=-1, keepdims=True)
        return np.where(norm > 1e-6, out / np.maximum(norm, 1e-6), 0.0).astype(np.float32)
    elif kind == "depth":
        out = img[..., :1]
    else:
        raise LtraceError(f"unknown ground-truth kind {kind!r}")
    return block_mean(out.astype(np.float32), downscale)


def load_relit(path: Path, camera: Camera, background: np.ndarray, downscale: int = 1) -> np.ndarray:
    """A relit image (H,W,3) linear at the downscaled size, composited on the background when it has alpha."""
    rgb, alpha = _linear_rgba(path, (camera.width, camera.height))
    if alpha is not None:
        rgb = alpha[..., None] * rgb + (1.0 - alpha[..., None]) * background
    return block_mean(rgb.astype(np.float32), downscale)
