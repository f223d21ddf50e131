"""instant-ngp / nerfstudio reader: ``transforms.json`` with COLMAP intrinsics and distortion.

Cameras: ``cameras.from_ngp_frame`` (OpenGL camera-to-world, fl_x fl_y cx cy, OpenCV k1 k2 p1
p2; per-frame keys override the file's). Distortion is kept in the camera and undone per *ray*
(``rays.camera_rays`` undistorts each pixel iteratively): images are stored unresampled, so no
pixel is interpolated and the stored pixels are exactly the photographs.
Frames whose image file is missing are skipped and the notes say which; an optional per-frame
``mask_path`` gives the mask. Splits: none in the format; a seeded split.
Normalization: from the camera arrangement and the format's scene box (no masks, no mesh).
Centre: the point nearest to all optical axes (least squares; colmap2nerf moves it to the
origin). Radius: instant-ngp's loader maps transforms units p to p * scale + offset (defaults
0.33 and 0.5) and reconstructs the unit cube [0,1]^3 as the object (aabb_scale 1), so the
object's bound is that cube's sphere, radius (sqrt(3) / 2) / scale (2.62 units by default). On
the fox this sphere's silhouette contains the fox in every view; the largest sphere each camera
sees whole (median over cameras, radius 1.40) cuts its head off in most views, because a
hand-held capture has close-ups.
"""

from __future__ import annotations

import math
from pathlib import Path

from ltcli.cameras import from_ngp_frame
from ltcli.datasets.common import load_json, require, resolve_image, seeded_split
from ltcli.datasets.source import SourceScene, SourceView
from ltcli.errors import LtraceError

TRANSFORMS = "transforms.json"
NGP_DEFAULT_SCALE = 0.33      # instant-ngp's nerf loader default ("scale" in transforms.json)


def detect(root: Path) -> bool:
    """True when the folder has transforms.json."""
    return (root / TRANSFORMS).is_file()


def read(root: Path, seed: int = 0) -> SourceScene:
    """Read the frames whose images exist (cameras in the file's world units)."""
    path = root / TRANSFORMS
    meta = load_json(path)
    frames = require(meta, "frames", path)
    if not isinstance(frames, list) or not frames:
        raise LtraceError(f"{path}: 'frames' must be a non-empty list")
    views: list[SourceView] = []
    missing: list[str] = []
    for i, fr in enumerate(frames):
        rel = require(fr, "file_path", f"{path} frame {i}")
        img = resolve_image(root, rel)
        if img is None:
            missing.append(rel)
            continue
        cam = from_ngp_frame(meta, fr, what=f"{path.name} frame {i}")
        mask = None
        if fr.get("mask_path"):
            mask = resolve_image(root, fr["mask_path"])
            if mask is None:
                raise LtraceError(f"{path} frame {i}: mask {fr['mask_path']!r} not found")
        views.append(SourceView(Path(rel).stem, "train", cam, img, mask))
    if not views:
        raise LtraceError(f"{path}: none of the {len(frames)} listed images exist")
    names = [v.name for v in views]
    if len(set(names)) != len(names):
        for i, v in enumerate(views):
            v.name = f"{i:04d}_{v.name}"
    for v, split in zip(views, seeded_split(len(views), seed)):
        v.split = split
    notes = [f"{len(missing)} of {len(frames)} listed images are missing and were skipped "
             f"(first: {missing[0]})"] if missing else []
    scale = float(meta.get("scale", NGP_DEFAULT_SCALE))
    if not scale > 0:
        raise LtraceError(f"{path}: 'scale' must be positive, got {scale}")
    return SourceScene("ngp", root, views, "camera_axes", bound_radius=0.5 * math.sqrt(3.0) / scale,
                       notes=notes, split_source="seeded")
