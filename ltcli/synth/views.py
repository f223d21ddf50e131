"""Camera placement for synthetic datasets (NeRF-synthetic / NeRFactor style) and camera frames.

All cameras sit on a sphere of radius ``DISTANCE`` around the origin, look at the origin, +Z up,
with a horizontal field of view ``FOV_X`` (the unit sphere, angular radius asin(1/3) = 19.5 deg,
fits inside every view). Train views are uniform on the upper hemisphere between elevations
``TRAIN_ELEVATION``; val and test views follow circles at fixed elevations. Everything is
deterministic from the seed.

Frames (all camera-to-world, 4x4, world units):
- OpenCV (ltrace's own): x right, y down, z forward.
- OpenGL/Blender (NeRFactor's ``cam_transform_mat``): x right, y up, z backward.
- Mitsuba ``perspective`` ``to_world``: x left, y up, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DISTANCE = 3.0
FOV_X = np.radians(40.0)
TRAIN_ELEVATION = (np.radians(5.0), np.radians(80.0))
VAL_ELEVATION = np.radians(20.0)
TEST_ELEVATION = np.radians(35.0)

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_CV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass(frozen=True)
class View:
    """One synthetic camera: ``name`` like ``train_007``, OpenCV ``c2w`` (4, 4), square image."""

    name: str
    split: str
    c2w: np.ndarray
    res: int
    fov_x: float = FOV_X

    @property
    def focal(self) -> float:
        """fx = fy in pixels (square pixels, principal point at the image centre)."""
        return 0.5 * self.res / np.tan(0.5 * self.fov_x)

    def opengl_c2w(self) -> np.ndarray:
        return self.c2w @ _CV_TO_GL

    def mitsuba_to_world(self) -> np.ndarray:
        return self.c2w @ _CV_TO_MITSUBA

    def camera_dict(self) -> dict:
        """The ltrace Camera fields (contracts.md): OpenCV, pixel centre of (0,0) at (0.5, 0.5)."""
        return {"width": self.res, "height": self.res, "fx": self.focal, "fy": self.focal,
                "cx": 0.5 * self.res, "cy": 0.5 * self.res, "c2w": self.c2w.tolist(), "distortion": None}


def look_at(eye: np.ndarray, target: np.ndarray | None = None, up: np.ndarray | None = None) -> np.ndarray:
    """OpenCV camera-to-world (4, 4) of a camera at ``eye`` looking at ``target`` (default origin),
    image up as close to ``up`` (default +Z) as possible. ``eye - target`` must not be parallel to up."""
    eye = np.asarray(eye, float)
    target = np.zeros(3) if target is None else np.asarray(target, float)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    n = np.linalg.norm(r)
    if n < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    r /= n
    d = np.cross(f, r)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, d, f, eye
    return m


def _on_sphere(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    ce = np.cos(elevation)
    return DISTANCE * np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)], axis=-1)


def train_views(n: int, res: int, seed: int) -> list[View]:
    """``n`` cameras uniform in solid angle on the upper hemisphere band ``TRAIN_ELEVATION``."""
    rng = np.random.default_rng([seed, 0])
    lo, hi = np.sin(TRAIN_ELEVATION[0]), np.sin(TRAIN_ELEVATION[1])
    elev = np.arcsin(rng.uniform(lo, hi, n))
    azim = rng.uniform(0, 2 * np.pi, n)
    return [View(f"train_{i:03d}", "train", look_at(e), res) for i, e in enumerate(_on_sphere(azim, elev))]


def circle_views(split: str, n: int, res: int, seed: int) -> list[View]:
    """``n`` cameras evenly spaced on a circle (val: elevation 20 deg, test: 35 deg), the start
    azimuth drawn from the seed; test is offset half a step from val."""
    rng = np.random.default_rng([seed, 1])
    start = rng.uniform(0, 2 * np.pi)
    elevation = VAL_ELEVATION if split == "val" else TEST_ELEVATION
    offset = 0.0 if split == "val" else 0.5
    azim = start + 2 * np.pi * (np.arange(n) + offset) / max(n, 1)
    eyes = _on_sphere(azim, np.full(n, elevation))
    return [View(f"{split}_{i:03d}", split, look_at(e), res) for i, e in enumerate(eyes)]


def nerfactor_metadata(view: View) -> dict:
    """The camera fields NeRFactor writes in ``metadata.json`` (OpenGL c2w as 16 comma-separated
    row-major numbers, horizontal field of view in radians, image size)."""
    return {"cam_transform_mat": ",".join(repr(float(x)) for x in view.opengl_c2w().ravel()),
            "cam_angle_x": float(view.fov_x), "imh": view.res, "imw": view.res}
