"""Helpers shared by the dataset readers: strict JSON access and seeded splits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from ltcli.errors import LtraceError
from ltcli.io.images import one_line

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".exr", ".JPG", ".PNG", ".JPEG")


def load_json(path: Path) -> Any:
    """Parse a JSON file; unreadable or invalid JSON raises LtraceError naming the file."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise LtraceError(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise LtraceError(f"{path} is not valid JSON (line {exc.lineno}: {exc.msg})") from None


def require(d: Any, key: str, where: Path | str) -> Any:
    """d[key], or a one-line LtraceError naming the missing key and the file."""
    if not isinstance(d, dict) or key not in d:
        raise LtraceError(f"{where}: missing key {key!r}")
    return d[key]


def resolve_image(root: Path, rel: str) -> Path | None:
    """The image file a dataset json names (relative to ``root``), trying common extensions
    when the name has none (NeRF-synthetic omits '.png'). None when no such file exists."""
    p = (root / rel).resolve()
    if p.suffix in IMAGE_EXTS and p.is_file():
        return p
    for ext in IMAGE_EXTS:
        q = p.with_name(p.name + ext)
        if q.is_file():
            return q
    return None


def evenly_spaced(n: int, k: int) -> np.ndarray:
    """Indices of min(k, n) items evenly spaced over n in order, the first and the last
    included (a camera path's views around the whole path, not one stretch of it)."""
    if n <= 0 or k <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(int))


def seeded_split(n: int, seed: int, holdout: int | None = None) -> list[str]:
    """Split labels for n views of a format without splits: a seeded random permutation gives
    ``holdout`` views each to val and test, the rest to train. ``holdout`` None: max(1,
    round(n/8)) when n >= 3 (fewer views all train); 0: every view trains. At least one view must
    stay in train."""
    labels = ["train"] * n
    if holdout is None:
        if n < 3:
            return labels
        k = max(1, int(round(n / 8)))
    elif not 0 <= 2 * holdout < n:
        raise LtraceError(f"holdout {holdout}: must be 0 to {(n - 1) // 2} for {n} views "
                          f"(at least one view stays in train)")
    else:
        k = holdout
    perm = np.random.default_rng(seed).permutation(n)
    for i in perm[:k]:
        labels[i] = "val"
    for i in perm[k:2 * k]:
        labels[i] = "test"
    return labels


def image_size(path: Path) -> tuple[int, int, int]:
    """(width, height, channels) from an image file's header, without decoding pixels."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise LtraceError(f"cannot read image {path}: {one_line(oiio.geterror())}")
    spec = inp.spec()
    inp.close()
    return int(spec.width), int(spec.height), int(spec.nchannels)
