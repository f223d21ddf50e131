"""The relighting contact sheet: a grid of views (rows) x probes (columns), sRGB PNG.

An optional header row shows each probe's light on the grid (nearest-neighbour enlarged to the
tile width, divided by its 99th-percentile luma so that dim and bright probes are both
readable). Tiles are block-mean thumbnails (``ltcli.datasets.load.block_mean``) of the linear
renders, with the long side near ``tile`` pixels, on a dark grey (linear 0.18) background.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltcli.datasets.load import block_mean
from ltcli.errors import LtraceError
from ltcli.io import images
from ltcli.relight.exposure import luma

GAP = 4
BACKGROUND = 0.18


def probe_swatch(light: np.ndarray, h: int, w: int, width: int) -> np.ndarray:
    """(h * w, 3) light -> (~width / 2, ~width, 3) linear display image, 99th-percentile luma -> 1."""
    img = np.asarray(light, np.float32).reshape(h, w, 3)
    ref = float(np.percentile(luma(img), 99))
    img = img / ref if ref > 0 else img
    k = max(1, width // w)
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1)


def contact_sheet(path: str | Path, rows: list[list[np.ndarray]], header: list[np.ndarray] | None = None,
                  tile: int = 128) -> np.ndarray:
    """Write and return the sheet (linear float32 (H, W, 3)); ``rows[i][j]``: view i under probe j,
    linear (h, w, 3); ``header[j]``: a display image for column j (``probe_swatch``)."""
    if not rows or not rows[0] or any(len(r) != len(rows[0]) for r in rows):
        raise LtraceError("contact sheet: need a non-empty, rectangular grid of images")
    thumbs = [[block_mean(np.asarray(im, np.float32)[..., :3], max(1, max(im.shape[:2]) // tile)) for im in r]
              for r in rows]
    grid = ([list(header)] if header is not None else []) + thumbs
    n_cols = len(rows[0])
    if header is not None and len(header) != n_cols:
        raise LtraceError(f"contact sheet: {len(header)} header images for {n_cols} columns")
    col_w = [max(r[j].shape[1] for r in grid) for j in range(n_cols)]
    row_h = [max(im.shape[0] for im in r) for r in grid]
    sheet = np.full((sum(row_h) + GAP * (len(grid) + 1), sum(col_w) + GAP * (n_cols + 1), 3), BACKGROUND,
                    np.float32)
    y = GAP
    for r, hh in zip(grid, row_h):
        x = GAP
        for im, ww in zip(r, col_w):
            sheet[y:y + im.shape[0], x:x + im.shape[1]] = im[..., :3]
            x += ww + GAP
        y += hh + GAP
    images.write_png(path, sheet)
    return sheet
