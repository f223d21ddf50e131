"""Camera rays in the world frame (OpenCV cameras of ``ltcli.cameras``; distortion undone)."""

from __future__ import annotations

import numpy as np

from ltcli.cameras import Camera


def pixel_centers(width: int, height: int) -> np.ndarray:
    """Continuous coordinates of every pixel centre, row-major: (H*W, 2) float64 (u, v),
    u = column + 0.5, v = row + 0.5."""
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def camera_rays(cam: Camera, pixels: np.ndarray | None = None,
                dtype: type = np.float32) -> tuple[np.ndarray, np.ndarray]:
    """World-space rays through pixels.

    pixels: (N,2) continuous image coordinates (u right, v down; pixel (0,0) centre at 0.5, 0.5),
    default all pixel centres row-major (N = H*W). Distorted cameras are undistorted per ray
    (iteratively, to 1e-5 px), so each ray passes exactly through the scene point seen at that
    pixel of the *original* image. Returns (origins (N,3), directions (N,3) unit length), world
    frame, computed in float64 and returned as ``dtype``.
    """
    uv = pixel_centers(cam.width, cam.height) if pixels is None else np.asarray(pixels, np.float64).reshape(-1, 2)
    xy = cam.pixels_to_normalized(uv)
    d_cam = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d = d_cam @ cam.c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(cam.c2w[:3, 3], d.shape)
    return o.astype(dtype), d.astype(dtype)
