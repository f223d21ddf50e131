"""An analytic test scene for the NeuS tests: a sphere rendered by exact ray casting.

Sphere of radius ``R`` at the origin, view-independent color ``0.15 + 0.7 * (n + 1) / 2`` (n the
outward normal), on a white background; cameras on a sphere of radius 2.6 looking at the
origin (OpenCV axes). Ground truth is closed form: the SDF is ``|x| - R``.
"""

from __future__ import annotations

import numpy as np
import torch

from ltcli.cameras import Camera
from ltcli.neus.views import ViewRays
from ltcli.rays import camera_rays

RADIUS = 0.5


def look_at_c2w(eye: np.ndarray, target: np.ndarray = np.zeros(3), up: np.ndarray = np.array([0, 0, 1.0])) -> np.ndarray:
    """OpenCV camera-to-world (x right, y down, z forward) at ``eye`` looking at ``target``."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, eye
    return c2w


def cameras(n: int, size: int, seed: int = 0) -> list[Camera]:
    """``n`` cameras spread over the upper and lower hemispheres (Fibonacci spiral), ``size``^2 px."""
    i = np.arange(n) + 0.5
    zc = 1.0 - 2.0 * i / n * 0.8 - 0.1
    phi = np.pi * (1 + 5 ** 0.5) * i + seed
    r = np.sqrt(1 - zc ** 2)
    eyes = 2.6 * np.stack([r * np.cos(phi), r * np.sin(phi), zc], -1)
    f = size / (2 * np.tan(np.radians(20)))
    return [Camera(size, size, f, f, size / 2, size / 2, look_at_c2w(e)) for e in eyes]


def render(cam: Camera, radius: float = RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """Exact render: rgb (H, W, 3) on white, alpha (H, W) in {0, 1} (one ray per pixel centre)."""
    o, d = camera_rays(cam, dtype=np.float64)
    b = (o * d).sum(-1)
    disc = b ** 2 - ((o ** 2).sum(-1) - radius ** 2)
    hit = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    n = (o + t[:, None] * d) / radius
    rgb = np.where(hit[:, None], 0.15 + 0.7 * (n + 1) / 2, 1.0)
    return (rgb.reshape(cam.height, cam.width, 3).astype(np.float32),
            hit.reshape(cam.height, cam.width).astype(np.float32))


def views(n: int, size: int, seed: int = 0) -> list[ViewRays]:
    """Rendered views of the sphere as :class:`ViewRays`."""
    out = []
    for k, cam in enumerate(cameras(n, size, seed)):
        rgb, a = render(cam)
        out.append(ViewRays.from_camera(f"v{k:03d}", cam, rgb, a))
    return out


WHITE = torch.ones(3)


def write_blender(root, n_train: int, n_val: int, n_test: int, size: int) -> None:
    """A NeRF-synthetic folder of the sphere: transforms_{train,val,test}.json + RGBA PNGs (OpenGL poses)."""
    import json
    from pathlib import Path

    from ltcli.io.images import write_png

    root = Path(root)
    cams = cameras(n_train + n_val + n_test, size)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    a, b = n_train, n_train + n_val
    for split, idx in (("train", range(a)), ("val", range(a, b)), ("test", range(b, b + n_test))):
        (root / split).mkdir(parents=True, exist_ok=True)
        frames = []
        for k in idx:
            rgb, a = render(cams[k])
            write_png(root / split / f"r_{k}.png", np.concatenate([rgb, a[..., None]], -1))
            frames.append({"file_path": f"./{split}/r_{k}", "transform_matrix": (cams[k].c2w @ flip).tolist()})
        fov = 2 * np.arctan(size / (2 * cams[0].fx))
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": fov, "frames": frames}))
