"""Readers on the real datasets under $LTRACE_DATA (default ../shared/data); skipped when absent."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ltcli.cameras import decompose_projection
from ltcli.datasets import read_source
from ltcli.io.images import read_image
from ltcli.datasets.normalize import Normalization, axes_meeting_point, visual_hull_sphere
from ltcli.rays import camera_rays
from ltcli.paths import data_root

DATA = data_root()
MV = DATA / "multiview"
pytestmark = pytest.mark.data


def _need(name: str) -> Path:
    p = MV / name
    if not p.is_dir():
        pytest.skip(f"{p} not present")
    return p


def _ray_distance_to_origin(cam, mask: np.ndarray) -> np.ndarray:
    """For the pixels where mask (H,W) is set: closest distance of the pixel's ray (t >= 0) to
    the origin, (M,)."""
    rows, cols = np.nonzero(mask)
    o, d = camera_rays(cam, np.stack([cols + 0.5, rows + 0.5], 1), dtype=np.float64)
    t = np.maximum(-(o * d).sum(1), 0.0)
    return np.linalg.norm(o + t[:, None] * d, axis=1)


def test_lego_unit_sphere_contains_every_foreground_pixel():
    src = read_source(_need("nerf_synthetic_lego_400"))
    assert src.format == "blender"
    counts = {s: sum(v.split == s for v in src.views) for s in ("train", "val", "test")}
    assert counts == {"train": 100, "val": 8, "test": 192}
    with ThreadPoolExecutor(2) as ex:
        alphas = list(ex.map(lambda v: read_image(v.image)[..., 3], src.views))
    norm = Normalization.from_sphere(*visual_hull_sphere([v.camera for v in src.views], alphas), "visual_hull")
    worst = 0.0
    for v, a in zip(src.views, alphas):
        cam = norm.camera(v.camera)
        assert np.linalg.norm(cam.center) > 1.0          # every camera outside the unit sphere
        fg = a > 0.5
        assert fg.any()
        worst = max(worst, float(_ray_distance_to_origin(cam, fg).max()))
    assert worst < 1.0
    assert worst > 0.8        # and the sphere is not loose


def test_dtu_decomposition_reproduces_world_mat_and_masks_fit_scale_mat_sphere():
    root = _need("dtu_scan24_neus")
    npz = np.load(root / "cameras_sphere.npz")
    n = 0
    for k in npz.files:
        if not k.startswith("world_mat_") or k.startswith("world_mat_inv"):
            continue
        P = npz[k][:3].astype(np.float64)
        K, R, t, lam = decompose_projection(P)
        assert np.all(np.diag(K) > 0) and np.linalg.det(R) == pytest.approx(1.0)
        rec = lam * K @ np.hstack([R, t[:, None]])
        assert np.abs(rec - P).max() <= 1e-6 * np.abs(P).max()
        n += 1
    assert n == 49
    src = read_source(root)
    assert len(src.views) == 13 and "13 of 49" in src.notes[0]
    scale, center = src.given_normalization
    norm = Normalization(scale, center, "given")
    for v in src.views:
        # world_mat_i's own projection of a point equals the converted camera's (+0.5 px shift)
        i = int(v.name)
        p = np.array([[5.0, -20.0, 600.0]])
        h = npz[f"world_mat_{i}"][:3].astype(np.float64) @ np.append(p[0], 1.0)
        np.testing.assert_allclose(v.camera.project(p)[0][0], h[:2] / h[2] + 0.5, atol=1e-6)
        fg = read_image(v.mask)[..., 0] > 0.5
        sub = np.zeros_like(fg)
        sub[::3, ::3] = fg[::3, ::3]                      # every 9th pixel keeps the test fast
        assert sub.any() and _ray_distance_to_origin(norm.camera(v.camera), sub).max() < 1.0


def test_fox_undistortion_round_trip_and_unit_sphere_placement():
    src = read_source(_need("instant_ngp_fox"))
    assert src.format == "ngp" and len(src.views) == 67
    cam = src.views[0].camera
    assert cam.distortion is not None
    v, u = np.mgrid[0:cam.height + 1:8, 0:cam.width + 1:8]
    px = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    back = cam.normalized_to_pixels(cam.pixels_to_normalized(px))
    assert np.abs(back - px).max() < 1e-4
    center = axes_meeting_point([v.camera for v in src.views])
    assert np.linalg.norm(center) < 0.1           # colmap2nerf moved the axes' meeting point to the origin
    assert src.bound_radius == pytest.approx(0.5 * np.sqrt(3) / 0.33)
    norm = Normalization.from_sphere(center, src.bound_radius, "camera_axes")
    for view in src.views:
        c = norm.camera(view.camera)
        assert np.linalg.norm(c.center) > 1.0        # every camera outside the unit sphere
        uv, z = c.project(np.zeros((1, 3)))          # and looking at its centre
        assert z[0] > 0 and 0 <= uv[0, 0] <= c.width and 0 <= uv[0, 1] <= c.height


def _orb(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """ORB keypoints (N,2) as full-resolution (u, v) pixel coordinates and descriptors, found on
    the grey image averaged over 2x2 blocks."""
    from skimage.feature import ORB

    grey = read_image(path)[..., :3].mean(-1)
    grey = grey[: grey.shape[0] // 2 * 2, : grey.shape[1] // 2 * 2].reshape(grey.shape[0] // 2, 2, grey.shape[1] // 2, 2).mean((1, 3))
    orb = ORB(n_keypoints=800, fast_threshold=0.05)
    orb.detect_and_extract(grey)
    return orb.keypoints[:, ::-1] * 2.0 + 1.0, orb.descriptors   # block (r, c) centre -> (u, v)


@pytest.mark.parametrize("pair", [(0, 3), (20, 23)])
def test_fox_cameras_agree_with_matched_image_features(pair):
    """Independent truth: the photographs. Features matched between two views, triangulated
    with the cameras (rays undistorted), reproject onto both views within a pixel."""
    from skimage.feature import match_descriptors

    src = read_source(_need("instant_ngp_fox"))
    a, b = (src.views[i] for i in pair)
    (ka, fa), (kb, fb) = _orb(a.image), _orb(b.image)
    m = match_descriptors(fa, fb, cross_check=True, max_ratio=0.8)
    assert len(m) > 50
    pa, pb = ka[m[:, 0]], kb[m[:, 1]]
    oa, da = camera_rays(a.camera, pa, dtype=np.float64)
    ob, db = camera_rays(b.camera, pb, dtype=np.float64)
    w = oa - ob
    aa, ab, bb = (da * da).sum(1), (da * db).sum(1), (db * db).sum(1)
    d, e = (da * w).sum(1), (db * w).sum(1)
    den = aa * bb - ab * ab
    s, t = (ab * e - bb * d) / den, (aa * e - ab * d) / den
    X = 0.5 * (oa + s[:, None] * da + ob + t[:, None] * db)        # midpoint of closest approach
    err = np.maximum(np.linalg.norm(a.camera.project(X)[0] - pa, axis=1),
                     np.linalg.norm(b.camera.project(X)[0] - pb, axis=1))
    err = np.where(np.isfinite(err), err, np.inf)
    assert np.mean((s > 0) & (t > 0)) > 0.95                       # in front of both cameras
    assert np.median(err) < 1.0 and np.mean(err < 2.0) > 0.9
