"""Blender / NeRF-synthetic reader: ``transforms_{train,val,test}.json`` + RGBA PNGs.

Cameras: ``transform_matrix`` is an OpenGL camera-to-world (Blender), ``camera_angle_x`` the
horizontal field of view; fx = fy, principal point at the image centre (w/2, h/2).
Splits: as the files define them. A folder without ``transforms_val.json`` (the lego-400 copy
here has train and test only) gets a val split of ``VAL_FROM_TEST`` evenly spaced test views,
which leave the test split; the notes say so.
Normalization: no ground-truth mesh, so the bounding sphere of a visual hull carved from the
alpha masks (``normalize.visual_hull_sphere``), which contains the object by construction.
Not ingested: the ``r_*_depth_*.png`` / ``r_*_normal_*.png`` files of the test split (8-bit
Blender encodings without a metric scale).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltcli.cameras import focal_from_fov, from_opengl_c2w
from ltcli.datasets.common import evenly_spaced, image_size, load_json, require, resolve_image
from ltcli.datasets.source import SPLITS, SourceScene, SourceView
from ltcli.errors import LtraceError

VAL_FROM_TEST = 8


def detect(root: Path) -> bool:
    """True when the folder has any transforms_{train,val,test}.json."""
    return any((root / f"transforms_{s}.json").is_file() for s in SPLITS)


def read(root: Path, seed: int = 0) -> SourceScene:
    """Read the views of a NeRF-synthetic folder (cameras in Blender world units)."""
    views: list[SourceView] = []
    notes: list[str] = []
    for split in SPLITS:
        path = root / f"transforms_{split}.json"
        if not path.is_file():
            continue
        meta = load_json(path)
        fov = float(require(meta, "camera_angle_x", path))
        frames = require(meta, "frames", path)
        if not isinstance(frames, list) or not frames:
            raise LtraceError(f"{path}: 'frames' must be a non-empty list")
        size: tuple[int, int] | None = None
        for i, fr in enumerate(frames):
            rel = require(fr, "file_path", f"{path} frame {i}")
            img = resolve_image(root, rel)
            if img is None:
                raise LtraceError(f"{path} frame {i}: image {rel!r} not found")
            if size is None:
                size = image_size(img)[:2]
            w, h = size
            f = focal_from_fov(fov, w)
            cam = from_opengl_c2w(np.asarray(require(fr, "transform_matrix", f"{path} frame {i}")),
                                  w, h, f, f, w / 2.0, h / 2.0, what=f"{path.name} frame {i}")
            views.append(SourceView(f"{split}_{Path(rel).name}", split, cam, img))
    if not views:
        raise LtraceError(f"{root}: no transforms_*.json with frames")
    have = {v.split for v in views}
    if "val" not in have and "test" in have:
        test = [v for v in views if v.split == "test"]
        pick = evenly_spaced(len(test), min(VAL_FROM_TEST, len(test) - 1))
        for j in pick:
            test[j].split = "val"
        notes.append(f"no transforms_val.json: {len(pick)} evenly spaced test views became the val split "
                     f"({len(test) - len(pick)} test views remain)")
    return SourceScene("blender", root, views, "visual_hull", notes=notes)
