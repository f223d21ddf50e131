"""Contact sheets of synthetic datasets (the README's "Built-in scenes" pictures).

``python -m ltcli.synth.sheet OUT_DIR [PROBE_DIR]`` renders every built-in scene small and writes
``OUT_DIR/<scene>.png`` (``make scenes-readme``); relit tiles only when PROBE_DIR exists.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ltcli.io import images
from ltcli.synth import scenes
from ltcli.synth.writer import SynthOptions, synthesize

BACKGROUND = 0.05  # linear grey behind the object
GAP = 2


def _tile(path: Path, *, srgb: bool) -> np.ndarray:
    """A view PNG (straight alpha in its last channel) over the background, as display values (H, W, 3) in [0, 1].
    ``srgb``: the PNG holds sRGB-encoded color (composite in linear light); otherwise it holds
    data (normals, depth) shown as stored."""
    img = images.read_image(path)
    a, color = img[..., -1:], img[..., :-1]                  # RGBA, or gray + alpha (depth.png)
    color = np.repeat(color, 3, axis=-1) if color.shape[-1] == 1 else color
    if srgb:
        return images.linear_to_srgb(a * images.srgb_to_linear(color) + (1 - a) * BACKGROUND)
    return a * color + (1 - a) * images.linear_to_srgb(np.float32(BACKGROUND))


def contact_sheet(root: Path, out: Path, *, columns: int = 6) -> None:
    """Two rows of ``columns`` tiles from a synth folder: train views under the training probe,
    then albedo, normals and depth of train_000; val_000 relit under each test probe and OLAT texel."""
    train = sorted(root.glob("train_*"))
    first_row = [(p / "rgba.png", True) for p in train[: columns - 3]]
    first_row += [(train[0] / "albedo.png", True), (train[0] / "normal.png", False), (train[0] / "depth.png", False)]
    val = root / "val_000"
    relit = sorted(p for p in val.glob("rgba_*.png") if not p.stem.startswith("rgba_olat"))
    olat = sorted(val.glob("rgba_olat_*.png"))
    second_row = [(val / "rgba.png", True)] + [(p, True) for p in relit][: columns - 1 - min(2, len(olat))]
    second_row += [(p, True) for p in olat][: columns - len(second_row)]
    rows = [[_tile(p, srgb=s) for p, s in row] for row in (first_row, second_row)]
    h, w = rows[0][0].shape[:2]
    sheet = np.full((2 * h + 3 * GAP, columns * w + (columns + 1) * GAP, 3), 1.0, np.float32)
    for r, row in enumerate(rows):
        for c, tile in enumerate(row):
            y, x = GAP + r * (h + GAP), GAP + c * (w + GAP)
            sheet[y:y + h, x:x + w] = tile
    images.write_png(out, sheet, srgb_encode=False)


def readme_sheets(out_dir: Path, probe_dir: Path | None, *, res: int = 112, spp: int = 64) -> list[Path]:
    """Render each built-in scene (6 train + 1 val + 1 test view) and write ``<scene>.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory(prefix="ltrace-sheets-") as tmp:
        for name in scenes.BUILTIN:
            ds = synthesize(Path(tmp) / name, SynthOptions(scene=name, views=6, eval_views=1, res=res, spp=spp, olat=2,
                                                            test_probes=None if probe_dir is None else str(probe_dir)))
            contact_sheet(ds, out_dir / f"{name}.png")
            written.append(out_dir / f"{name}.png")
    return written


if __name__ == "__main__":
    probes = Path(sys.argv[2]) if len(sys.argv) > 2 and Path(sys.argv[2]).is_dir() else None
    for p in readme_sheets(Path(sys.argv[1]), probes):
        print(f"{p}: {p.stat().st_size // 1024} KB")
