"""NeRFactor per-view reader: ``{train,val,test}_NNN/`` folders (the layout ``ltrace synth`` writes).

Per view: ``metadata.json`` with ``cam_transform_mat`` (OpenGL camera-to-world, 16 numbers as
a comma-separated string or a list, or a 4x4 list), ``cam_angle_x`` (horizontal FOV, radians),
``imh``, ``imw``; ``rgba.png`` (sRGB, alpha = coverage; ``rgba.exr``, linear, is preferred when
present with an alpha channel); optional ground truth: ``albedo.exr|png`` (PNG sRGB-encoded), ``normal.exr|png``
(world-space unit normals; PNG stores (n + 1) / 2, not sRGB), ``depth.exr`` (z-depth along the
camera axis in the folder's world units), and relit images ``rgba_<probe>.exr|png``.
Dataset level (optional): ``gt/mesh.ply``, ``gt/light_<H>x<W>.exr`` (the light on the light
grid), ``gt/light.exr`` (the full-resolution training probe), ``gt/material.json``.
Splits: from the folder prefixes. Normalization: bounding sphere of ``gt/mesh.ply`` when present,
else a visual hull of the alpha masks.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ltcli.cameras import focal_from_fov, from_opengl_c2w
from ltcli.datasets.common import image_size, load_json, require
from ltcli.datasets.source import SourceScene, SourceView
from ltcli.errors import LtraceError

VIEW_DIR = re.compile(r"^(train|val|test)_(\d+)$")
RELIT = re.compile(r"^rgba_(.+)\.(exr|png)$")


def _view_dirs(root: Path) -> list[Path]:
    dirs = [p for p in root.iterdir() if p.is_dir() and VIEW_DIR.match(p.name) and (p / "metadata.json").is_file()]
    split_order = {"train": 0, "val": 1, "test": 2}
    return sorted(dirs, key=lambda p: (split_order[VIEW_DIR.match(p.name)[1]], int(VIEW_DIR.match(p.name)[2])))


def detect(root: Path) -> bool:
    """True when the folder holds at least one <split>_NNN/metadata.json."""
    return bool(_view_dirs(root))


def _matrix(value: object, where: str) -> np.ndarray:
    """cam_transform_mat as 4x4: a comma-separated string of 16 numbers, or a (nested) list."""
    try:
        vals = [float(v) for v in value.split(",")] if isinstance(value, str) else np.asarray(value, np.float64).ravel().tolist()
    except (TypeError, ValueError):
        raise LtraceError(f"{where}: cam_transform_mat is not a list of 16 numbers") from None
    if len(vals) != 16:
        raise LtraceError(f"{where}: cam_transform_mat must have 16 numbers, got {len(vals)}")
    return np.asarray(vals, np.float64).reshape(4, 4)


def _prefer(d: Path, stem: str) -> Path | None:
    for ext in (".exr", ".png"):
        if (d / f"{stem}{ext}").is_file():
            return d / f"{stem}{ext}"
    return None


def read(root: Path, seed: int = 0) -> SourceScene:
    """Read every view folder's metadata (cameras in the folder's world units)."""
    views: list[SourceView] = []
    for d in _view_dirs(root):
        mpath = d / "metadata.json"
        meta = load_json(mpath)
        w, h = int(require(meta, "imw", mpath)), int(require(meta, "imh", mpath))
        f = focal_from_fov(float(require(meta, "cam_angle_x", mpath)), w)
        cam = from_opengl_c2w(_matrix(require(meta, "cam_transform_mat", mpath), str(mpath)),
                              w, h, f, f, w / 2.0, h / 2.0, what=str(mpath))
        img = _prefer(d, "rgba")
        if img is not None and img.suffix == ".exr" and image_size(img)[2] < 4 and (d / "rgba.png").is_file():
            img = d / "rgba.png"          # an EXR without alpha would lose the mask
        if img is None:
            raise LtraceError(f"{d}: missing rgba.png")
        gt = {k: p for k in ("albedo", "normal", "depth") if (p := _prefer(d, k)) is not None}
        relit: dict[str, Path] = {}
        for p in sorted(d.iterdir()):
            m = RELIT.match(p.name)
            if m and (m[1] not in relit or p.suffix == ".exr"):
                relit[m[1]] = p
        views.append(SourceView(d.name, VIEW_DIR.match(d.name)[1], cam, img, None, gt, relit))
    if not views:
        raise LtraceError(f"{root}: no <split>_NNN/metadata.json view folders")
    gtd = root / "gt"
    mesh = gtd / "mesh.ply" if (gtd / "mesh.ply").is_file() else None
    lights = sorted(gtd.glob("light_*x*.exr")) if gtd.is_dir() else []
    probe = gtd / "light.exr" if (gtd / "light.exr").is_file() else None
    material = gtd / "material.json" if (gtd / "material.json").is_file() else None
    return SourceScene("nerfactor", root, views, "gt_mesh" if mesh else "visual_hull",
                       gt_mesh=mesh, gt_light=lights[0] if lights else None, gt_probe=probe,
                       gt_material=material)
