"""IDR / NeuS DTU reader: ``cameras_sphere.npz`` (``world_mat_i``, ``scale_mat_i``), ``image/``,
``mask/``.

Views: one per image file; the image's integer stem is the camera index i (``image/000004.png``
-> ``world_mat_4``). Cameras whose image is absent are skipped and the notes say how many
(the scan24 copy here has 13 of 49). Masks are matched by the same integer (``mask/004.png``:
NeuS names masks with 3 digits, images with 6); a present ``mask/`` folder that lacks the mask
of a present image is an error; without ``mask/`` the coverage is all ones.
Cameras: ``world_mat_i`` is a projection P = K [R | t] of the original (DTU, millimetre) world,
decomposed by ``cameras.from_projection``. Normalization: the NeuS convention, the format's own
``scale_mat`` (x_original = scale_mat @ x_normalized, a uniform scale plus a translation, the
same for every view): center = scale_mat[:3, 3], scale = 1 / scale_mat[0, 0].
Splits: the format has none; a seeded split (``common.seeded_split``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ltcli.cameras import from_projection
from ltcli.datasets.common import image_size, IMAGE_EXTS, seeded_split
from ltcli.datasets.source import SourceScene, SourceView
from ltcli.errors import LtraceError

CAMERAS = "cameras_sphere.npz"


def detect(root: Path) -> bool:
    """True when the folder has cameras_sphere.npz."""
    return (root / CAMERAS).is_file()


def _by_index(folder: Path) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            if p.suffix in IMAGE_EXTS and p.stem.isdigit():
                out[int(p.stem)] = p
    return out


def _scale_normalization(S: np.ndarray, where: str) -> tuple[float, np.ndarray]:
    """(scale, center) of a NeuS scale_mat (uniform scale + translation), validated."""
    if S.shape != (4, 4) or not np.all(np.isfinite(S)):
        raise LtraceError(f"{where}: scale_mat must be a finite 4x4 matrix")
    s = S[0, 0]
    if not (s > 0 and np.allclose(S[:3, :3], s * np.eye(3), rtol=1e-6, atol=1e-9 * s)
            and np.allclose(S[3], [0, 0, 0, 1])):
        raise LtraceError(f"{where}: scale_mat must be a uniform positive scale plus a translation")
    return 1.0 / float(s), S[:3, 3].astype(np.float64)


def read(root: Path, seed: int = 0) -> SourceScene:
    """Read the cameras of the views whose images exist (cameras in the original DTU units)."""
    try:
        npz = dict(np.load(root / CAMERAS))
    except (OSError, ValueError) as exc:
        raise LtraceError(f"cannot read {root / CAMERAS}: {exc}") from None
    images = _by_index(root / "image")
    if not images:
        raise LtraceError(f"{root}: no images in image/ (expected image/000000.png ...)")
    masks = _by_index(root / "mask")
    has_masks = (root / "mask").is_dir()
    n_cams = sum(1 for k in npz if k.startswith("world_mat_") and not k.startswith("world_mat_inv"))
    views: list[SourceView] = []
    norm: tuple[float, np.ndarray] | None = None
    size: tuple[int, int] | None = None
    for i, img in images.items():
        if f"world_mat_{i}" not in npz:
            raise LtraceError(f"{root / CAMERAS}: no world_mat_{i} for image {img.name}")
        if has_masks and i not in masks:
            raise LtraceError(f"{root / 'mask'}: missing mask for image {img.name} (expected {i:03d}.png)")
        S = np.asarray(npz.get(f"scale_mat_{i}", np.eye(4)), np.float64)
        this = _scale_normalization(S, f"{CAMERAS} scale_mat_{i}")
        if norm is None:
            norm = this
        elif not (np.isclose(norm[0], this[0]) and np.allclose(norm[1], this[1])):
            raise LtraceError(f"{CAMERAS}: scale_mat_{i} differs from the other views' scale_mat")
        if size is None:
            size = image_size(img)[:2]
        cam = from_projection(np.asarray(npz[f"world_mat_{i}"], np.float64), size[0], size[1],
                              what=f"{CAMERAS} world_mat_{i}")
        views.append(SourceView(f"{i:06d}", "train", cam, img, masks.get(i)))
    for v, split in zip(views, seeded_split(len(views), seed)):
        v.split = split
    notes = [f"{len(views)} of {n_cams} cameras have images; ingested those"] if len(views) < n_cams else []
    if not has_masks:
        notes.append("no mask/ folder: coverage is all ones")
    return SourceScene("dtu", root, views, "given", given_normalization=norm, notes=notes, split_source="seeded")
