"""The one camera model of ltrace and the converters from every dataset convention into it.

Convention (OpenCV): camera axes x right, y down, z forward (the camera looks along +z).
``c2w`` is the 4x4 camera-to-world matrix (float64): its columns 0..2 are the camera axes in
world coordinates and column 3 the camera centre. Intrinsics are in pixels, with the *centre* of
pixel (row 0, column 0) at continuous image coordinate (0.5, 0.5), so an image spans
[0, width] x [0, height]. A camera point (x, y, z) projects to

    x' = x / z, y' = y / z,  (x'', y'') = distort(x', y'),  u = fx x'' + cx,  v = fy y'' + cy

with the OpenCV radial-tangential model (k1, k2, p1, p2)::

    r2 = x'^2 + y'^2,  radial = 1 + k1 r2 + k2 r2^2
    x'' = x' radial + 2 p1 x' y' + p2 (r2 + 2 x'^2)
    y'' = y' radial + p1 (r2 + 2 y'^2) + 2 p2 x' y'

Converters: OpenGL/Blender c2w (camera x right, y up, looking along -z: flip the y and z
axes), IDR/NeuS projection matrices (RQ decomposition of P = K [R | t]), instant-ngp /
nerfstudio json (OpenGL c2w, COLMAP intrinsics with distortion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ltcli.errors import LtraceError

#: Largest tolerated deviation of R^T R from the identity before a rotation is rejected.
ORTHONORMAL_TOL = 1e-4
#: Undistortion stops when the re-distorted point is this close to the target (pixels).
UNDISTORT_TOL_PX = 1e-5
UNDISTORT_MAX_ITERS = 50

#: OpenGL camera axes (x right, y up, -z forward) -> OpenCV camera axes: flip y and z.
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def validate_c2w(c2w: np.ndarray, what: str = "camera") -> np.ndarray:
    """Check a camera-to-world matrix and return it as (4,4) float64 with an exactly orthonormal
    rotation (the nearest rotation, by SVD, of one that is orthonormal within ORTHONORMAL_TOL).

    Raises LtraceError for a wrong shape, non-finite entries, a bottom row other than
    (0, 0, 0, 1), a non-orthonormal rotation, or a reflection (det < 0).
    """
    try:
        m = np.asarray(c2w, dtype=np.float64)
    except (TypeError, ValueError):
        raise LtraceError(f"{what}: camera matrix is not a numeric 4x4 array") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise LtraceError(f"{what}: camera matrix must be 4x4 or 3x4, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise LtraceError(f"{what}: camera matrix has NaN or infinite entries")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise LtraceError(f"{what}: camera matrix bottom row must be 0 0 0 1, got {m[3].tolist()}")
    r = m[:3, :3]
    dev = float(np.abs(r.T @ r - np.eye(3)).max())
    if dev > ORTHONORMAL_TOL:
        raise LtraceError(f"{what}: camera rotation is not orthonormal (|R^T R - I| = {dev:.3g})")
    if np.linalg.det(r) < 0:
        raise LtraceError(f"{what}: camera rotation is a reflection (det < 0)")
    u, _, vt = np.linalg.svd(r)
    out = m.copy()
    out[:3, :3] = u @ vt
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


@dataclass
class Camera:
    """A pinhole camera with optional OpenCV radial-tangential distortion (see module docstring).

    width, height: image size in pixels. fx, fy, cx, cy: pixels (pixel (0,0) centre at 0.5, 0.5).
    c2w: (4,4) float64 camera-to-world, OpenCV axes. distortion: (k1, k2, p1, p2) or None.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    c2w: np.ndarray = field(repr=False)
    distortion: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        self.width, self.height = int(self.width), int(self.height)
        if self.width < 1 or self.height < 1:
            raise LtraceError(f"camera image size must be positive, got {self.width}x{self.height}")
        vals = [self.fx, self.fy, self.cx, self.cy]
        if not all(math.isfinite(float(v)) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise LtraceError(f"camera intrinsics must be finite with fx, fy > 0, got {vals}")
        self.fx, self.fy, self.cx, self.cy = (float(v) for v in vals)
        self.c2w = validate_c2w(self.c2w)
        if self.distortion is not None:
            d = tuple(float(v) for v in self.distortion)
            if len(d) != 4 or not all(math.isfinite(v) for v in d):
                raise LtraceError(f"camera distortion must be 4 finite numbers k1 k2 p1 p2, got {d}")
            self.distortion = None if not any(d) else d  # type: ignore[assignment]

    # ------------------------------------------------------------------ serialization
    def to_dict(self) -> dict:
        """JSON-ready dict: width, height, fx, fy, cx, cy, c2w (4x4 nested list), distortion."""
        return {
            "width": self.width, "height": self.height,
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "c2w": self.c2w.tolist(),
            "distortion": list(self.distortion) if self.distortion is not None else None,
        }

    @staticmethod
    def from_dict(d: dict) -> "Camera":
        """Inverse of to_dict; missing keys raise LtraceError."""
        try:
            return Camera(d["width"], d["height"], d["fx"], d["fy"], d["cx"], d["cy"],
                          np.asarray(d["c2w"], dtype=np.float64),
                          tuple(d["distortion"]) if d.get("distortion") else None)
        except KeyError as exc:
            raise LtraceError(f"camera record is missing key {exc.args[0]!r}") from None

    # ------------------------------------------------------------------ geometry
    @property
    def K(self) -> np.ndarray:
        """(3,3) intrinsic matrix in this module's pixel convention (centre of pixel 0 at 0.5)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return self.c2w[:3, 3].copy()

    @property
    def w2c(self) -> np.ndarray:
        """(4,4) world-to-camera matrix."""
        r, t = self.c2w[:3, :3], self.c2w[:3, 3]
        out = np.eye(4)
        out[:3, :3] = r.T
        out[:3, 3] = -r.T @ t
        return out

    def scaled(self, factor: float) -> "Camera":
        """Camera of the image resized by ``factor``: size floor(W*factor) x floor(H*factor),
        intrinsics multiplied by ``factor`` (exact for block-averaging by 1/factor that crops the
        remainder at the right and bottom edges)."""
        if not factor > 0:
            raise LtraceError(f"camera scale factor must be positive, got {factor}")
        w, h = int(math.floor(self.width * factor + 1e-9)), int(math.floor(self.height * factor + 1e-9))
        return Camera(w, h, self.fx * factor, self.fy * factor, self.cx * factor, self.cy * factor,
                      self.c2w.copy(), self.distortion)

    def with_c2w(self, c2w: np.ndarray) -> "Camera":
        """The same intrinsics with another pose."""
        return Camera(self.width, self.height, self.fx, self.fy, self.cx, self.cy, c2w, self.distortion)

    def project(self, pts_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N,3) -> (uv (N,2) pixels, depth (N,) along the camera z axis).

        Points with depth <= 0 (behind the camera) get uv = NaN.
        """
        p = np.asarray(pts_world, dtype=np.float64).reshape(-1, 3)
        w2c = self.w2c
        pc = p @ w2c[:3, :3].T + w2c[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        return self.normalized_to_pixels(xy), z

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Undistorted normalized coordinates (N,2) (x/z, y/z) -> distorted pixels (N,2)."""
        d = distort(xy, self.distortion)
        return np.stack([self.fx * d[:, 0] + self.cx, self.fy * d[:, 1] + self.cy], axis=-1)

    def pixels_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N,2) -> undistorted normalized coordinates (N,2) (x/z, y/z), iterative."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        xd = np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy], axis=-1)
        tol = UNDISTORT_TOL_PX / max(self.fx, self.fy)
        return undistort(xd, self.distortion, tol=tol)


# ---------------------------------------------------------------------- distortion model
def distort(xy: np.ndarray, dist: tuple[float, float, float, float] | None) -> np.ndarray:
    """Apply OpenCV k1 k2 p1 p2 distortion to normalized coordinates (N,2) -> (N,2)."""
    xy = np.asarray(xy, dtype=np.float64)
    if dist is None:
        return xy.copy()
    k1, k2, p1, p2 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distort_jacobian(xy: np.ndarray, dist: tuple[float, float, float, float]) -> np.ndarray:
    """d distort / d xy at (N,2) -> (N,2,2)."""
    k1, k2, p1, p2 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    drad = 2.0 * k1 + 4.0 * k2 * r2          # d radial / d r2 * 2 (d r2/dx = 2x)
    j = np.empty((len(x), 2, 2))
    j[:, 0, 0] = radial + x * drad * x + 2.0 * p1 * y + 6.0 * p2 * x
    j[:, 0, 1] = x * drad * y + 2.0 * p1 * x + 2.0 * p2 * y
    j[:, 1, 0] = y * drad * x + 2.0 * p1 * x + 2.0 * p2 * y
    j[:, 1, 1] = radial + y * drad * y + 6.0 * p1 * y + 2.0 * p2 * x
    return j


def undistort(xd: np.ndarray, dist: tuple[float, float, float, float] | None,
              tol: float = 1e-8) -> np.ndarray:
    """Invert ``distort`` by Newton's method: distorted normalized coords (N,2) -> (N,2).

    Stops when every point re-distorts to within ``tol`` (normalized units) of its target.
    Raises LtraceError if some point does not converge (a distortion that folds over itself
    inside the image is not a valid camera).
    """
    xd = np.asarray(xd, dtype=np.float64)
    if dist is None:
        return xd.copy()
    x = xd.copy()
    active = np.arange(len(x))
    for _ in range(UNDISTORT_MAX_ITERS):
        res = distort(x[active], dist) - xd[active]
        bad = np.abs(res).max(axis=1) > tol
        active, res = active[bad], res[bad]
        if active.size == 0:
            return x
        j = _distort_jacobian(x[active], dist)
        x[active] -= np.linalg.solve(j, res[:, :, None])[:, :, 0]
    raise LtraceError(f"undistortion did not converge for {active.size} pixels "
                      f"(distortion {dist} folds over inside the image)")


# ---------------------------------------------------------------------- converters
def from_opengl_c2w(c2w_gl: np.ndarray, width: int, height: int, fx: float, fy: float,
                    cx: float, cy: float,
                    distortion: tuple[float, float, float, float] | None = None,
                    what: str = "camera") -> Camera:
    """Camera from an OpenGL/Blender camera-to-world matrix (x right, y up, looking along -z)."""
    c2w = validate_c2w(c2w_gl, what) @ OPENGL_TO_OPENCV
    return Camera(width, height, fx, fy, cx, cy, c2w, distortion)


LEVEL_MAX_TILT = 0.02    # cameras_up: largest mean (x . up)^2 of level cameras (about 8 deg rms)
LEVEL_MIN_SPREAD = 0.05  # ... and least second eigenvalue: x axes spread over about 13 deg of azimuth


def cameras_up(cameras: list[Camera]) -> np.ndarray:
    """(3,) unit vector in world coordinates: the scene's up as the photographer held the cameras.

    A level camera (no roll) has a horizontal x axis, so up is the direction most nearly
    perpendicular to every camera's x axis: the eigenvector of the least eigenvalue of the mean
    of x x^T, signed to agree with the mean of the cameras' up directions (-y of the OpenCV
    frame). That holds at any pitch, where the mean up leans away from the side the cameras look
    from (DTU's, which look down on the object from one side: 26 deg). The mean up itself is the
    answer when the x axes do not pin the axis down: cameras that roll (least eigenvalue over
    ``LEVEL_MAX_TILT``) or that all face one way (second eigenvalue under ``LEVEL_MIN_SPREAD``,
    e.g. a single camera). +Z when the up directions cancel."""
    if not cameras:
        return np.array([0.0, 0.0, 1.0])
    mean_up = -np.mean([c.c2w[:3, 1] for c in cameras], axis=0)
    x = np.array([c.c2w[:3, 0] for c in cameras], np.float64)
    w, v = np.linalg.eigh(x.T @ x / len(x))                  # ascending; the x axes are unit: sum(w) = 1
    if w[0] <= LEVEL_MAX_TILT and w[1] >= LEVEL_MIN_SPREAD:
        level = v[:, 0]
        return level if level @ mean_up >= 0 else -level
    n = float(np.linalg.norm(mean_up))
    return mean_up / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


def focal_from_fov(fov: float, size: float) -> float:
    """Focal length in pixels from a full field of view (radians) across ``size`` pixels."""
    if not (0.0 < fov < math.pi):
        raise LtraceError(f"field of view must be in (0, pi) radians, got {fov}")
    return 0.5 * size / math.tan(0.5 * fov)


def decompose_projection(P: np.ndarray, what: str = "projection") -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Decompose a 3x4 (or 4x4) projection matrix P = lam * K [R | t].

    Returns (K (3,3) upper triangular with positive diagonal and K[2,2] = 1, R (3,3) rotation
    with det +1, t (3,), lam the overall scale, sign included). K is in the matrix's own pixel
    convention (for IDR/NeuS/OpenCV: centre of pixel 0 at 0). Uses an RQ decomposition of
    P[:, :3], sign-fixed; the same result as cv2.decomposeProjectionMatrix up to its sign
    conventions.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape == (4, 4):
        P = P[:3]
    if P.shape != (3, 4):
        raise LtraceError(f"{what}: projection matrix must be 3x4 or 4x4, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise LtraceError(f"{what}: projection matrix has NaN or infinite entries")
    M = P[:, :3]
    det = np.linalg.det(M)
    if not abs(det) > 1e-12 * max(1.0, np.abs(M).max()) ** 3:
        raise LtraceError(f"{what}: projection matrix is singular")
    sign = 1.0 if det > 0 else -1.0
    U, Q = scipy.linalg.rq(sign * M)
    D = np.diag(np.sign(np.diag(U)))
    U, Q = U @ D, D @ Q                     # D = D^-1: U Q unchanged, diag(U) > 0
    lam = U[2, 2]
    K = U / lam
    t = np.linalg.solve(K, sign * P[:, 3] / lam)
    return K, Q, t, sign * lam


def from_projection(P: np.ndarray, width: int, height: int, what: str = "camera") -> Camera:
    """Camera from an OpenCV-convention projection matrix (IDR/NeuS ``world_mat @ scale_mat``).

    The matrix maps world points to pixels whose integer coordinates are pixel centres (NeuS
    samples pixels at 0..W-1 with it); ltrace puts pixel centres at +0.5, so cx, cy gain 0.5.
    Skew (K[0,1]) is rejected when it exceeds 1e-3 of fx, since the model has none.
    """
    K, R, t, _ = decompose_projection(P, what)
    if abs(K[0, 1]) > 1e-3 * K[0, 0]:
        raise LtraceError(f"{what}: projection has skew {K[0, 1]:.4g}, which the camera model lacks")
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = -R.T @ t
    return Camera(width, height, K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, c2w)


NGP_DISTORTION_KEYS = ("k1", "k2", "p1", "p2")


def from_ngp_frame(meta: dict, frame: dict, what: str = "frame") -> Camera:
    """Camera from an instant-ngp / nerfstudio transforms.json: the file-level intrinsics
    (``fl_x``, ``fl_y`` or ``camera_angle_x``/``camera_angle_y``, ``cx``, ``cy``, ``w``, ``h``,
    ``k1 k2 p1 p2``), each overridable per frame, and the frame's ``transform_matrix`` (an OpenGL
    camera-to-world). COLMAP and instant-ngp put pixel centres at +0.5, as ltrace does.

    Fisheye models and k3/k4 terms are refused (LtraceError), since the model has no such terms.
    """
    def get(key: str, default=None):
        return frame.get(key, meta.get(key, default))

    w, h = get("w"), get("h")
    if w is None or h is None:
        raise LtraceError(f"{what}: transforms.json needs 'w' and 'h' (image size)")
    w, h = float(w), float(h)
    fx, fy = get("fl_x"), get("fl_y")
    if fx is None:
        if get("camera_angle_x") is None:
            raise LtraceError(f"{what}: transforms.json needs 'fl_x' or 'camera_angle_x'")
        fx = focal_from_fov(float(get("camera_angle_x")), w)
    if fy is None:
        fy = focal_from_fov(float(get("camera_angle_y")), h) if get("camera_angle_y") is not None else fx
    if get("is_fisheye", False) or str(get("camera_model", "OPENCV")).upper() not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        raise LtraceError(f"{what}: camera model {get('camera_model', 'fisheye')!r} is not supported (OpenCV k1 k2 p1 p2 only)")
    for k in ("k3", "k4"):
        if float(get(k, 0.0) or 0.0) != 0.0:
            raise LtraceError(f"{what}: distortion term {k} is not supported (OpenCV k1 k2 p1 p2 only)")
    dist = tuple(float(get(k, 0.0) or 0.0) for k in NGP_DISTORTION_KEYS)
    if "transform_matrix" not in frame:
        raise LtraceError(f"{what}: frame has no 'transform_matrix'")
    return from_opengl_c2w(np.asarray(frame["transform_matrix"], dtype=np.float64), int(round(w)), int(round(h)),
                           float(fx), float(fy), float(get("cx", w / 2)), float(get("cy", h / 2)),
                           dist, what)  # type: ignore[arg-type]
