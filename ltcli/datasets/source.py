"""What a dataset reader returns: the views of a source folder, before images are loaded.

Cameras are in the source's own world units (OpenCV axes, ``ltcli.cameras``); ingest normalizes
them into the unit sphere afterwards (``ltcli.datasets.normalize``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ltcli.cameras import Camera

SPLITS = ("train", "val", "test")


@dataclass
class SourceView:
    """One view of a source folder.

    image: colour file (PNG/JPEG sRGB-encoded, or EXR linear). mask: separate mask file (its
    channel mean in [0,1] is the coverage) or None (alpha from the image, or all ones).
    gt: ground-truth maps by kind ("albedo", "normal", "depth") -> file. relit: probe -> file.
    """

    name: str
    split: str
    camera: Camera
    image: Path
    mask: Path | None = None
    gt: dict[str, Path] = field(default_factory=dict)
    relit: dict[str, Path] = field(default_factory=dict)


@dataclass
class SourceScene:
    """A whole source folder as a reader sees it.

    normalization: how to put it in the unit sphere, one of "gt_mesh" (bounding sphere of
    ``gt_mesh``), "given" (``given_normalization`` (scale, center (3,)) from the format itself,
    e.g. the NeuS scale_mat), "visual_hull" (bounding sphere of a visual hull of the masks),
    "camera_axes" (centre: the optical axes' meeting point; radius: ``bound_radius``, from the
    format). notes: one-line remarks for the user (skipped views, made-up splits...).
    """

    format: str
    root: Path
    views: list[SourceView]
    normalization: str
    given_normalization: tuple[float, np.ndarray] | None = None
    bound_radius: float | None = None
    gt_mesh: Path | None = None
    gt_light: Path | None = None      # light on the light grid (e.g. 16x32), lat-long EXR
    gt_probe: Path | None = None      # full-resolution training probe, lat-long EXR
    gt_material: Path | None = None
    notes: list[str] = field(default_factory=list)
    split_source: str = "format"      # "format": splits as the folder defines them; "seeded": made here
