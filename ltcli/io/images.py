"""Image files (PNG, JPEG, EXR, Radiance HDR) through OpenImageIO, and the sRGB transfer curve.

Arrays are float32 (H, W, C), row 0 at the top, channels in the file's canonical order
(R, G, B[, A]; OIIO reorders EXR's alphabetical storage). Alpha is *unassociated* as PNG stores
it: color is read and written as stored, never premultiplied (OIIO would premultiply by
default; an RGBA PNG's color under alpha = 0 survives). Color spaces:

- integer formats (PNG/JPEG/TIFF, 8 or 16 bit) hold *sRGB-encoded* values; ``read_image`` returns
  them in [0, 1] still encoded, ``read_linear`` decodes the color channels (alpha stays as is);
- float formats (EXR, HDR) hold *linear* values (Rec.709 primaries) and are returned as stored.

``write_png`` encodes linear values to sRGB by default, clips to [0, 1] and quantizes by rounding.
Every writer writes to a temporary file in the target folder and renames it, so a failed write
never leaves a half-written file; every error from a bad file is a one-line ``LtraceError``
naming the path.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ltcli.errors import LtraceError

#: IEC 61966-2-1 constants: decode threshold (encoded), encode threshold (linear), slope, gamma.
SRGB_DECODE_THRESHOLD = 0.04045
SRGB_ENCODE_THRESHOLD = 0.0031308
SRGB_LINEAR_SLOPE = 12.92
SRGB_GAMMA = 2.4
SRGB_OFFSET = 0.055

_FLOAT_BASETYPES = (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
_JPEG_EXTENSIONS = (".jpg", ".jpeg")


def _float_dtype(x: np.ndarray) -> type:
    return x.dtype.type if np.issubdtype(x.dtype, np.floating) else np.float64


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values -> linear, IEC 61966-2-1 piecewise curve (any shape).

    ``x <= 0.04045``: ``x / 12.92``; above: ``((x + 0.055) / 1.055) ** 2.4``. Computed in float64
    and returned in the input's float dtype (float64 for integer input). Values outside [0, 1]
    follow the curve extended odd-symmetrically (``f(-x) = -f(x)``), so the pair stays inverse.
    """
    x = np.asarray(x)
    a = np.abs(x.astype(np.float64))
    lin = np.where(a <= SRGB_DECODE_THRESHOLD, a / SRGB_LINEAR_SLOPE,
                   ((a + SRGB_OFFSET) / (1.0 + SRGB_OFFSET)) ** SRGB_GAMMA)
    return (np.sign(x) * lin).astype(_float_dtype(x))


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values -> sRGB-encoded, IEC 61966-2-1 piecewise curve (any shape).

    ``x <= 0.0031308``: ``12.92 * x``; above: ``1.055 * x ** (1/2.4) - 0.055``. Same dtype and
    odd-symmetric extension as ``srgb_to_linear``; no clipping.
    """
    x = np.asarray(x)
    a = np.abs(x.astype(np.float64))
    enc = np.where(a <= SRGB_ENCODE_THRESHOLD, a * SRGB_LINEAR_SLOPE,
                   (1.0 + SRGB_OFFSET) * a ** (1.0 / SRGB_GAMMA) - SRGB_OFFSET)
    return (np.sign(x) * enc).astype(_float_dtype(x))


def one_line(msg: str) -> str:
    """The first non-empty line of an error message (library errors are often multi-line)."""
    lines = [ln.strip() for ln in str(msg).splitlines() if ln.strip()]
    return lines[0] if lines else "unknown error"


def _read(path: str | os.PathLike) -> tuple[np.ndarray, oiio.ImageSpec]:
    """Read the first subimage as float32 (H, W, C) plus its spec; LtraceError on failure."""
    p = Path(path)
    if not p.is_file():
        raise LtraceError(f"image not found: {p}")
    _check_png_complete(p)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)   # values as stored: no premultiplication
    inp = oiio.ImageInput.open(str(p), config)
    if inp is None:
        raise LtraceError(f"cannot read image {p}: {one_line(oiio.geterror())}")
    try:
        spec = inp.spec()
        px = inp.read_image(format="float")
        err = inp.geterror()
    finally:
        inp.close()
    if px is None or err:
        raise LtraceError(f"cannot read image {p} (truncated or corrupt?): {one_line(err)}")
    px = np.asarray(px, dtype=np.float32)
    if px.ndim == 2:
        px = px[:, :, None]
    if px.size == 0:
        raise LtraceError(f"image {p} is empty")
    return px, spec


def _check_png_complete(path: Path) -> None:
    """A PNG must end with its IEND chunk; checking first keeps libpng from printing its own
    error line to stderr for the common case of a truncated file (ours is the only line)."""
    if path.suffix.lower() != ".png":
        return
    with open(path, "rb") as f:
        f.seek(max(path.stat().st_size - 12, 0))
        tail = f.read()
    if len(tail) < 12 or tail[4:8] != b"IEND":
        raise LtraceError(f"cannot read image {path} (truncated or corrupt?): no PNG end chunk")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as float32 (H, W, C), values as stored.

    PNG/JPEG: [0, 1] *sRGB-encoded* (not linearized). EXR/HDR: linear as stored.
    """
    return _read(path)[0]


def read_linear(path: str | os.PathLike) -> np.ndarray:
    """Read an image as linear float32 (H, W, C).

    Integer formats (PNG/JPEG) have their color channels sRGB-decoded (alpha untouched);
    float formats (EXR/HDR) are returned as stored.
    """
    px, spec = _read(path)
    if spec.format.basetype in _FLOAT_BASETYPES:
        return px
    color = [c for c in range(px.shape[2]) if c != spec.alpha_channel]
    px[:, :, color] = srgb_to_linear(px[:, :, color])
    return px


def _as_hwc(img: np.ndarray, path: Path) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4) or img.shape[0] == 0 or img.shape[1] == 0:
        raise LtraceError(f"cannot write {path}: expected an (H,W) or (H,W,1..4) image, got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise LtraceError(f"cannot write {path}: expected a float image, got {img.dtype}")
    if np.isnan(img).any():
        raise LtraceError(f"cannot write {path}: image contains NaN")
    return img


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same extension); rename it to ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    dst = Path(path)
    if not dst.parent.is_dir():
        raise LtraceError(f"cannot write {dst}: folder {dst.parent} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.stem}.", suffix=dst.suffix, dir=dst.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)                     # mkstemp makes 0600; artifacts are shared files
        os.replace(tmp, dst)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _write_oiio(path: Path, pixels: np.ndarray, fmt: "oiio.TypeDesc | str") -> None:
    h, w, c = pixels.shape
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise LtraceError(f"cannot write {path}: {one_line(oiio.geterror())}")
        spec = oiio.ImageSpec(w, h, c, fmt)
        spec.attribute("oiio:UnassociatedAlpha", 1)  # write color as given, not un-premultiplied
        ok = out.open(str(tmp), spec) and out.write_image(np.ascontiguousarray(pixels))
        err = out.geterror()
        out.close()
        if not ok:
            raise LtraceError(f"cannot write {path}: {one_line(err)}")


def _encode(img: np.ndarray, srgb_encode: bool) -> np.ndarray:
    """sRGB-encode the color channels (not alpha: channel 2 of 2, 4 of 4) when asked."""
    if not srgb_encode:
        return img
    img = img.astype(np.float64)
    color = slice(0, img.shape[2] - 1) if img.shape[2] in (2, 4) else slice(None)
    img[:, :, color] = linear_to_srgb(img[:, :, color])
    return img


def write_png(path: str | os.PathLike, linear_or_srgb: np.ndarray, *, srgb_encode: bool = True,
              bits: int = 8) -> None:
    """Write a float image (H, W) or (H, W, C<=4) as an 8-bit (or ``bits=16``) PNG.

    With ``srgb_encode`` (default) the input is linear and its color channels are sRGB-encoded
    (alpha is written linearly); otherwise the input is already encoded. Values are clipped to
    [0, 1] (+inf -> 1) and rounded to the nearest code. NaN is an error.
    """
    p = Path(path)
    if bits not in (8, 16):
        raise LtraceError(f"cannot write {p}: PNG bit depth must be 8 or 16, got {bits}")
    _write_quantized(p, _encode(_as_hwc(linear_or_srgb, p), srgb_encode), bits)


def _write_quantized(path: Path, img: np.ndarray, bits: int) -> None:
    """Clip (H, W, C) values to [0, 1], round to ``bits``-bit codes and write through OIIO."""
    q = np.round(np.clip(img, 0.0, 1.0) * (2 ** bits - 1)).astype(np.uint8 if bits == 8 else np.uint16)
    _write_oiio(path, q, "uint8" if bits == 8 else "uint16")


def write_image(path: str | os.PathLike, img: np.ndarray) -> None:
    """Write a *linear* float image (H, W[, C]) by extension.

    ``.png``/``.jpg``: sRGB-encoded 8-bit (as ``write_png``); ``.exr``: float32 through
    ``exr.write_rgb_exr`` (1 channel -> Y, 3 -> RGB, 4 -> RGBA); ``.hdr``: Radiance RGBE.
    """
    p = Path(path)
    ext = p.suffix.lower()
    img = _as_hwc(img, p)
    if ext == ".png":
        write_png(p, img)
    elif ext in _JPEG_EXTENSIONS:
        _write_quantized(p, _encode(img, True), 8)
    elif ext == ".exr":
        from ltcli.io import exr  # local: exr imports this module for its PNG previews

        exr.write_rgb_exr(p, img if img.shape[2] != 1 else img[:, :, 0], half=False)
    elif ext == ".hdr":
        if img.shape[2] != 3:
            raise LtraceError(f"cannot write {p}: Radiance HDR needs 3 channels, got {img.shape[2]}")
        _write_oiio(p, img.astype(np.float32), "float")
    else:
        raise LtraceError(f"cannot write {p}: unknown image extension {ext!r} (png, jpg, exr, hdr)")
