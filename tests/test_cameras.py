"""Camera model, converters and rays against closed forms (no data needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ltcli.cameras import (Camera, _distort_jacobian, decompose_projection, distort, focal_from_fov,
                           from_ngp_frame, from_opengl_c2w, from_projection, undistort)
from ltcli.errors import LtraceError
from ltcli.rays import camera_rays

FOX_DIST = (0.0578421, -0.0805099, -0.000980296, 0.00015575)


def _look_at_gl(eye: np.ndarray) -> np.ndarray:
    """OpenGL c2w at eye looking at the origin with world +Z up (Blender)."""
    back = eye / np.linalg.norm(eye)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye
    return m


def test_opengl_camera_axes_map_to_image_axes():
    # Blender camera on +Y looking at the origin, world +Z up: world +Z is image up (smaller v),
    # world -X is image right for a camera looking along -Y.
    cam = from_opengl_c2w(_look_at_gl(np.array([0.0, 5.0, 0.0])), 100, 80, 50.0, 50.0, 50.0, 40.0)
    uv, z = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [50.0, 40.0], atol=1e-9)
    np.testing.assert_allclose(z, [5.0, 5.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(uv[1], [50.0, 40.0 - 50.0 / 5.0], atol=1e-9)
    np.testing.assert_allclose(uv[2], [50.0 + 50.0 / 5.0, 40.0], atol=1e-9)


def test_behind_camera_projects_to_nan():
    cam = from_opengl_c2w(_look_at_gl(np.array([3.0, 0.0, 0.0])), 10, 10, 5.0, 5.0, 5.0, 5.0)
    uv, z = cam.project(np.array([[6.0, 0.0, 0.0]]))
    assert z[0] < 0 and np.all(np.isnan(uv))


def test_focal_from_fov_closed_form():
    assert focal_from_fov(math.pi / 2, 200) == pytest.approx(100.0)
    with pytest.raises(LtraceError):
        focal_from_fov(0.0, 200)


def test_rays_reproject_to_their_pixels_with_distortion():
    rng = np.random.default_rng(0)
    c2w = np.eye(4)
    c2w[:3, :3] = Rotation.random(random_state=1).as_matrix()
    c2w[:3, 3] = [0.3, -1.0, 2.0]
    cam = Camera(1080, 1920, 1375.52, 1374.49, 554.558, 965.268, c2w, FOX_DIST)
    px = rng.uniform([0, 0], [1080, 1920], size=(500, 2))
    o, d = camera_rays(cam, px, dtype=np.float64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    depth = rng.uniform(0.5, 10.0, size=(500, 1))
    uv, _ = cam.project(o + depth * d)
    assert np.abs(uv - px).max() < 1e-4


def test_default_rays_are_pixel_centres_row_major():
    cam = Camera(4, 3, 2.0, 2.0, 2.0, 1.5, np.eye(4))
    o, d = camera_rays(cam, dtype=np.float64)
    assert d.shape == (12, 3)
    # pixel (row 0, col 1) has centre (1.5, 0.5): direction ((1.5-2)/2, (0.5-1.5)/2, 1)
    want = np.array([-0.25, -0.5, 1.0]) / np.linalg.norm([-0.25, -0.5, 1.0])
    np.testing.assert_allclose(d[1], want, atol=1e-12)
    np.testing.assert_allclose(o, 0.0)


def test_undistort_inverts_distort_and_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.45, 0.45, size=(1000, 2))
    xd = distort(xy, FOX_DIST)
    np.testing.assert_allclose(undistort(xd, FOX_DIST, tol=1e-12), xy, atol=1e-11)
    h = 1e-6
    j = _distort_jacobian(xy[:20], FOX_DIST)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (distort(xy[:20] + e, FOX_DIST) - distort(xy[:20] - e, FOX_DIST)) / (2 * h)
        np.testing.assert_allclose(j[:, :, k], fd, atol=1e-8)


def test_distortion_closed_form_single_point():
    # x' = 0.1, y' = 0.2: r2 = 0.05; radial = 1 + 0.1*0.05 + 0.01*0.0025 = 1.005025
    d = distort(np.array([[0.1, 0.2]]), (0.1, 0.01, 0.001, 0.002))[0]
    assert d[0] == pytest.approx(0.1 * 1.005025 + 2 * 0.001 * 0.02 + 0.002 * (0.05 + 0.02), abs=1e-15)
    assert d[1] == pytest.approx(0.2 * 1.005025 + 0.001 * (0.05 + 0.08) + 2 * 0.002 * 0.02, abs=1e-15)


def test_folding_distortion_is_refused():
    with pytest.raises(LtraceError, match="did not converge"):
        undistort(np.array([[3.0, 3.0]]), (-0.5, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("lam", [1.0, -3.7, 250.0])
def test_decompose_projection_recovers_k_r_t(lam):
    K = np.array([[2892.3, 0.0, 823.2], [0.0, 2883.2, 619.1], [0.0, 0.0, 1.0]])
    R = Rotation.from_euler("xyz", [0.3, -1.2, 2.5]).as_matrix()
    t = np.array([10.0, -20.0, 700.0])
    P = lam * K @ np.hstack([R, t[:, None]])
    K2, R2, t2, lam2 = decompose_projection(P)
    np.testing.assert_allclose(K2, K, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, rtol=1e-10)
    assert lam2 == pytest.approx(lam)


def test_from_projection_shifts_pixel_centres_by_half():
    K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    P = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    cam = from_projection(P, 100, 80)
    pt = np.array([[0.2, -0.1, 2.0]])
    hom = P @ np.append(pt[0], 1.0)
    uv, _ = cam.project(pt)
    np.testing.assert_allclose(uv[0], hom[:2] / hom[2] + 0.5, atol=1e-10)
    np.testing.assert_allclose(cam.K, K + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]), atol=1e-10)


@pytest.mark.parametrize("bad, msg", [
    (np.full((4, 4), np.nan), "NaN"),
    (np.diag([1.0, 1.0, 1.3, 1.0]), "not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
    (np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "bottom row"),
    (np.eye(3), "4x4"),
    ([["a"] * 4] * 4, "numeric"),
])
def test_bad_matrices_are_refused(bad, msg):
    with pytest.raises(LtraceError, match=msg):
        from_opengl_c2w(bad, 10, 10, 5.0, 5.0, 5.0, 5.0)


def test_tiny_rotation_error_is_projected_to_exact_rotation():
    m = np.eye(4)
    m[0, 1] = 1e-6
    cam = Camera(10, 10, 5, 5, 5, 5, m)
    np.testing.assert_allclose(cam.c2w[:3, :3].T @ cam.c2w[:3, :3], np.eye(3), atol=1e-14)


def test_bad_intrinsics_and_singular_projection_are_refused():
    with pytest.raises(LtraceError):
        Camera(10, 10, -5, 5, 5, 5, np.eye(4))
    with pytest.raises(LtraceError):
        Camera(10, 10, 5, float("nan"), 5, 5, np.eye(4))
    with pytest.raises(LtraceError, match="singular"):
        decompose_projection(np.zeros((3, 4)))


def test_scaled_camera_matches_scaled_pixel_coordinates():
    cam = Camera(401, 300, 500.0, 510.0, 200.5, 150.0, _look_at_gl(np.array([1.0, 2.0, 3.0])) @ np.diag([1, -1, -1, 1]))
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (200, 150)
    pts = np.random.default_rng(3).normal(size=(50, 3)) * 0.3
    np.testing.assert_allclose(half.project(pts)[0], 0.5 * cam.project(pts)[0], atol=1e-9)


def test_to_dict_round_trip():
    cam = Camera(64, 48, 60.0, 61.0, 32.0, 24.5, np.eye(4), FOX_DIST)
    back = Camera.from_dict(cam.to_dict())
    assert back.to_dict() == cam.to_dict()
    with pytest.raises(LtraceError, match="missing key"):
        Camera.from_dict({"width": 3})


def test_ngp_frame_intrinsics_and_overrides():
    meta = {"w": 100, "h": 50, "camera_angle_x": math.pi / 2, "k1": 0.1}
    frame = {"transform_matrix": np.eye(4).tolist(), "cy": 20.0}
    cam = from_ngp_frame(meta, frame)
    assert cam.fx == pytest.approx(50.0) and cam.fy == pytest.approx(50.0)
    assert (cam.cx, cam.cy) == (50.0, 20.0)
    assert cam.distortion == (0.1, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(cam.c2w[:3, 2], [0.0, 0.0, -1.0])   # OpenGL -z forward
    with pytest.raises(LtraceError, match="fisheye|not supported"):
        from_ngp_frame({**meta, "is_fisheye": True}, frame)
    with pytest.raises(LtraceError, match="k3"):
        from_ngp_frame({**meta, "k3": 0.01}, frame)
    with pytest.raises(LtraceError, match="fl_x"):
        from_ngp_frame({"w": 100, "h": 50}, frame)
