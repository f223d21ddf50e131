"""OpenEXR files with arbitrary named channels and header attributes (``OpenEXR.File`` API).

Channels are passed and returned as ONE 2-D (H, W) array per name: the binding treats an
(H, W, N) array under one key as RGBA and silently drops the rest. OpenEXR stores channels
sorted by name, so ``read_exr`` returns them in that stored order (``vis.000`` .. ``vis.511``
stay in index order because the indices are zero-padded; R, G, B come back as B, G, R, which
``read_rgb_exr`` reorders). Values are linear; pixel type half (default) or float32; ZIP
compression by default.

Header attributes (``attrs``) may be ``int`` (32-bit range; the binding writes 0 for larger
ones, so they are refused), ``float`` (stored as a 32-bit EXR ``float``: 0.1 reads back as
0.10000000149011612; put values that need float64 in the artifact manifest instead) or ``str``.
Any other type (lists, bools, numpy arrays) is refused rather than silently dropped.
Non-finite pixels are refused, and so are values beyond the half range (|x| > 65504) when
writing half, instead of being stored as inf.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Union

import numpy as np
import OpenEXR

from ltcli.errors import LtraceError
from ltcli.io import images

AttrValue = Union[int, float, str]

HALF_MAX = 65504.0
_INT32 = (-(2 ** 31), 2 ** 31 - 1)
_FLOAT32_MAX = float(np.finfo(np.float32).max)

COMPRESSIONS = {
    "none": OpenEXR.NO_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
    "zip": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION, "pxr24": OpenEXR.PXR24_COMPRESSION,
    "b44": OpenEXR.B44_COMPRESSION, "b44a": OpenEXR.B44A_COMPRESSION, "dwaa": OpenEXR.DWAA_COMPRESSION,
    "dwab": OpenEXR.DWAB_COMPRESSION,
}

#: Header attributes that describe the file itself; ``read_exr`` leaves them out of ``attrs``.
STANDARD_ATTRS = frozenset({
    "channels", "compression", "dataWindow", "displayWindow", "lineOrder", "pixelAspectRatio",
    "screenWindowCenter", "screenWindowWidth", "type", "tiles", "name", "version", "chunkCount",
})


def texel_channel_names(n: int, prefix: str = "vis") -> list[str]:
    """Channel names for per-light-texel data: ``prefix.000`` .. ``prefix.{n-1}``, zero-padded to
    max(3, digits of n-1) so that EXR's sorted storage order equals the texel index order."""
    if n < 1:
        raise LtraceError(f"need at least one texel channel, got {n}")
    width = max(3, len(str(n - 1)))
    return [f"{prefix}.{k:0{width}d}" for k in range(n)]


def _check_attrs(path: Path, attrs: dict[str, AttrValue]) -> dict[str, AttrValue]:
    out: dict[str, AttrValue] = {}
    for key, val in attrs.items():
        if not isinstance(key, str) or not key or key in STANDARD_ATTRS:
            raise LtraceError(f"cannot write {path}: invalid EXR attribute name {key!r}")
        if isinstance(val, (bool, np.bool_)):
            raise LtraceError(f"cannot write {path}: attribute {key!r} is a bool; store it as an int 0/1")
        if isinstance(val, (int, np.integer)):
            if not _INT32[0] <= int(val) <= _INT32[1]:
                raise LtraceError(f"cannot write {path}: int attribute {key!r}={val} is outside the 32-bit range")
            out[key] = int(val)
        elif isinstance(val, (float, np.floating)):
            if not np.isfinite(val) or abs(float(val)) > _FLOAT32_MAX:
                raise LtraceError(f"cannot write {path}: float attribute {key!r}={val} is not a finite 32-bit float")
            out[key] = float(val)
        elif isinstance(val, str):
            out[key] = val
        else:
            raise LtraceError(f"cannot write {path}: attribute {key!r} has type {type(val).__name__}; "
                              "EXR attributes must be int, float or str")
    return out


def _check_channels(path: Path, channels: dict[str, np.ndarray], half: bool) -> dict[str, np.ndarray]:
    if not channels:
        raise LtraceError(f"cannot write {path}: no channels given")
    shape = None
    out: dict[str, np.ndarray] = {}
    for name, arr in channels.items():
        if not isinstance(name, str) or not name:
            raise LtraceError(f"cannot write {path}: invalid channel name {name!r}")
        a = np.asarray(arr)
        if a.ndim != 2 or a.size == 0:
            raise LtraceError(f"cannot write {path}: channel {name!r} must be a non-empty 2-D (H,W) array, "
                              f"got shape {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise LtraceError(f"cannot write {path}: channel {name!r} has shape {a.shape}, others {shape}")
        if not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
            raise LtraceError(f"cannot write {path}: channel {name!r} has non-numeric dtype {a.dtype}")
        with np.errstate(over="ignore"):
            a32 = np.ascontiguousarray(a, dtype=np.float32)   # one pass; float64 beyond float32 -> inf
        lo, hi = float(a32.min()), float(a32.max())          # NaN propagates through min/max
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise LtraceError(f"cannot write {path}: channel {name!r} contains NaN or inf "
                              "(or values beyond the float32 range)")
        peak = max(-lo, hi)
        if half and peak > HALF_MAX:
            raise LtraceError(f"cannot write {path}: channel {name!r} has |value| {peak:g} beyond "
                              "half (max 65504); write with half=False")
        out[name] = a32.astype(np.float16) if half else a32
    return out


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], *, half: bool = True,
              compression: str = "zip", attrs: dict[str, AttrValue] | None = None) -> None:
    """Write named 2-D channels ``{name: (H, W)}`` (linear values) to a scanline EXR.

    ``half``: store IEEE half (values must be within +-65504) or float32. ``compression``: one of
    ``COMPRESSIONS`` (lossless: none, rle, zips, zip, piz; lossy: pxr24, b44, b44a, dwaa, dwab).
    ``attrs``: extra header attributes (int, float, str; see the module docstring).
    Atomic: written to a temporary file beside ``path`` and renamed.
    """
    p = Path(path)
    if compression.lower() not in COMPRESSIONS:
        raise LtraceError(f"cannot write {p}: unknown EXR compression {compression!r} "
                          f"(one of {', '.join(COMPRESSIONS)})")
    chans = _check_channels(p, channels, half)
    header: dict[str, object] = dict(_check_attrs(p, attrs or {}))
    header["compression"] = COMPRESSIONS[compression.lower()]
    header["type"] = OpenEXR.scanlineimage
    with images.atomic_path(p) as tmp:
        try:
            with OpenEXR.File(header, chans) as f:
                f.write(str(tmp))
        except (RuntimeError, ValueError, TypeError) as e:
            raise LtraceError(f"cannot write {p}: {images.one_line(str(e))}") from None


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, AttrValue]]:
    """Read an EXR's first part: ``({name: (H, W) float32}, attrs)``.

    Channels come in stored (name-sorted) order; ``attrs`` holds the non-standard header
    attributes (``STANDARD_ATTRS`` left out). Missing, truncated or corrupt files raise LtraceError.
    """
    p = Path(path)
    if not p.is_file():
        raise LtraceError(f"EXR not found: {p}")
    try:
        with OpenEXR.File(str(p), separate_channels=True) as f:
            # copy inside the block: the File's dicts are emptied when it closes
            attrs = {k: v for k, v in f.header().items() if k not in STANDARD_ATTRS}
            chans = {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except (RuntimeError, ValueError, TypeError) as e:
        raise LtraceError(f"cannot read EXR {p} (truncated or corrupt?): {images.one_line(str(e))}") from None
    if not chans:
        raise LtraceError(f"EXR {p} has no channels")
    return chans, attrs


def write_rgb_exr(path: str | os.PathLike, img: np.ndarray, half: bool = False,
                  attrs: dict[str, AttrValue] | None = None, *, compression: str = "zip",
                  preview: bool = True) -> None:
    """Write a linear image (H, W, 3|4) as channels R, G, B[, A] ((H, W) or (H, W, 1) -> Y).

    ``preview``: also write ``<path minus .exr>.png``, an 8-bit sRGB-encoded, clipped preview
    (exposure 1; alpha kept), as every EXR in an artifact gets one.
    """
    p = Path(path)
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 2:
        names: tuple[str, ...] = ("Y",)
        planes = [a]
    elif a.ndim == 3 and a.shape[2] in (3, 4):
        names = ("R", "G", "B", "A")[: a.shape[2]]
        planes = [a[:, :, c] for c in range(a.shape[2])]
    else:
        raise LtraceError(f"cannot write {p}: expected an (H,W), (H,W,3) or (H,W,4) image, got shape {a.shape}")
    write_exr(p, dict(zip(names, planes)), half=half, compression=compression, attrs=attrs)
    if preview:
        images.write_png(p.with_suffix(".png"), a)


def read_rgb_exr(path: str | os.PathLike) -> np.ndarray:
    """Read channels R, G, B[, A] as float32 (H, W, 3|4) (a Y-only file gives (H, W, 1))."""
    p = Path(path)
    chans, _ = read_exr(p)
    if all(c in chans for c in "RGB"):
        names = ["R", "G", "B"] + (["A"] if "A" in chans else [])
    elif "Y" in chans:
        names = ["Y"]
    else:
        raise LtraceError(f"EXR {p} has no R,G,B or Y channels (it has {', '.join(list(chans)[:8])})")
    return np.stack([chans[n] for n in names], axis=-1)
