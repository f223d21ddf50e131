"""Readers on tiny hand-made folders: detection, conventions, and every kind of bad input.

The builders here (also used by test_ingest.py) render an analytic sphere with explicit
OpenGL/Blender pinhole math, independent of ltcli.cameras.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from ltcli.datasets import detect_format, read_source
from ltcli.datasets.common import evenly_spaced
from ltcli.datasets.load import decode_srgb, load_view, write_preview
from ltcli.errors import LtraceError
from ltcli.io import exr, images

SPHERE_C = np.array([0.1, -0.2, 0.3])
SPHERE_R = 0.5
FOV = 0.9
SIZE = 32


def gl_look_at(eye: np.ndarray, target: np.ndarray = SPHERE_C) -> np.ndarray:
    """OpenGL camera-to-world (x right, y up, looking along -z) at eye, world +Z up."""
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


def eyes(n: int, dist: float = 3.0) -> list[np.ndarray]:
    """n camera positions around SPHERE_C (a spiral over the upper and lower hemispheres)."""
    out = []
    for i in range(n):
        z = 0.8 - 1.4 * i / max(n - 1, 1)
        a = 2.4 * i
        out.append(SPHERE_C + dist * np.array([math.sqrt(1 - z * z) * math.cos(a), math.sqrt(1 - z * z) * math.sin(a), z]))
    return out


def render_sphere(c2w_gl: np.ndarray, size: int = SIZE, fov: float = FOV):
    """Per pixel of a size x size pinhole (fx = fy = size / 2 / tan(fov/2), centre size/2):
    (hit (H,W) bool, world normal (H,W,3), z-depth (H,W)) of the analytic sphere."""
    f = 0.5 * size / math.tan(0.5 * fov)
    v, u = np.mgrid[0:size, 0:size] + 0.5
    d_cam = np.stack([(u - size / 2) / f, -(v - size / 2) / f, -np.ones_like(u)], -1)
    d = d_cam @ c2w_gl[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = c2w_gl[:3, 3]
    oc = o - SPHERE_C
    b = (d * oc).sum(-1)
    disc = b * b - (oc @ oc - SPHERE_R ** 2)
    hit = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    p = o + t[..., None] * d
    n = (p - SPHERE_C) / SPHERE_R
    zdepth = -((p - o) @ c2w_gl[:3, 2])
    return hit, np.where(hit[..., None], n, 0.0), np.where(hit, zdepth, 0.0)


def _rgba_png(path: Path, hit: np.ndarray, color=(0.8, 0.4, 0.2)) -> None:
    img = np.zeros(hit.shape + (4,), np.float32)
    img[..., :3] = np.where(hit[..., None], color, 0.3)   # colour under alpha 0 is ignored
    img[..., 3] = hit
    images.write_png(path, img, srgb_encode=False)


def make_blender(root: Path, n: int = {"train": 6, "test": 3}, size: int = SIZE) -> Path:  # type: ignore[assignment]
    """A NeRF-synthetic folder of the analytic sphere: transforms_<split>.json + RGBA PNGs."""
    root.mkdir(parents=True, exist_ok=True)
    k = 0
    all_eyes = eyes(sum(n.values()))
    for split, count in n.items():
        (root / split).mkdir(exist_ok=True)
        frames = []
        for i in range(count):
            m = gl_look_at(all_eyes[k])
            k += 1
            _rgba_png(root / split / f"r_{i}.png", render_sphere(m, size)[0])
            frames.append({"file_path": f"./{split}/r_{i}", "transform_matrix": m.tolist()})
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": FOV, "frames": frames}))
    return root


def make_nerfactor(root: Path, n: dict = {"train": 5, "val": 2, "test": 2}) -> Path:  # type: ignore[assignment]
    """A NeRFactor folder of the sphere with albedo/normal/depth/relit ground truth and gt/."""
    root.mkdir(parents=True, exist_ok=True)
    k = 0
    all_eyes = eyes(sum(n.values()))
    for split, count in n.items():
        for i in range(count):
            d = root / f"{split}_{i:03d}"
            d.mkdir()
            m = gl_look_at(all_eyes[k])
            k += 1
            hit, nrm, depth = render_sphere(m)
            _rgba_png(d / "rgba.png", hit)
            images.write_png(d / "albedo.png", np.where(hit[..., None], 0.6, 0.0).astype(np.float32), srgb_encode=False)
            images.write_png(d / "normal.png", ((nrm + 1) / 2).astype(np.float32), srgb_encode=False)
            exr.write_rgb_exr(d / "depth.exr", depth.astype(np.float32), preview=False)
            if split != "train":
                _rgba_png(d / "rgba_city.png", hit, (0.1, 0.2, 0.9))
            mat = ",".join(str(x) for x in m.ravel())
            (d / "metadata.json").write_text(json.dumps({"cam_transform_mat": mat, "cam_angle_x": FOV,
                                                         "imh": SIZE, "imw": SIZE}))
    (root / "gt").mkdir()
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_R)
    mesh.apply_translation(SPHERE_C)
    mesh.export(root / "gt" / "mesh.ply")
    light = np.zeros((16, 32, 3), np.float32)
    light[3, 7] = [5.0, 4.0, 3.0]
    exr.write_rgb_exr(root / "gt" / "light_16x32.exr", light, preview=False)
    exr.write_rgb_exr(root / "gt" / "light.exr", np.ones((64, 128, 3), np.float32), preview=False)
    (root / "gt" / "material.json").write_text(json.dumps({"roughness": 0.3}))
    return root


def make_dtu(root: Path, n_images: int = 4, n_cams: int = 6, with_masks: bool = True) -> Path:
    """A NeuS folder: cameras_sphere.npz (world_mat_i = K [R|t] of the sphere's world, scale_mat
    mapping the unit sphere onto a sphere of radius 2 around SPHERE_C), image/, mask/."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "image").mkdir()
    if with_masks:
        (root / "mask").mkdir()
    f = 0.5 * SIZE / math.tan(0.5 * FOV)
    K = np.array([[f, 0, SIZE / 2 - 0.5], [0, f, SIZE / 2 - 0.5], [0, 0, 1.0]])  # OpenCV: pixel centre 0
    S = np.diag([2.0, 2.0, 2.0, 1.0])
    S[:3, 3] = SPHERE_C
    mats = {}
    for i, e in enumerate(eyes(n_cams)):
        m = gl_look_at(e)
        c2w_cv = m @ np.diag([1.0, -1.0, -1.0, 1.0])
        w2c = np.linalg.inv(c2w_cv)
        P = np.eye(4)
        P[:3] = 7.0 * K @ w2c[:3]
        mats[f"world_mat_{i}"] = P
        mats[f"scale_mat_{i}"] = S
        if i < n_images:
            hit = render_sphere(m)[0]
            img = np.where(hit[..., None], [0.8, 0.4, 0.2], [0.1, 0.1, 0.1]).astype(np.float32)
            images.write_png(root / "image" / f"{i:06d}.png", img, srgb_encode=False)
            if with_masks:
                images.write_png(root / "mask" / f"{i:03d}.png", np.repeat(hit[..., None], 3, -1).astype(np.float32),
                                 srgb_encode=False)
    np.savez(root / "cameras_sphere.npz", **mats)
    return root


def make_ngp(root: Path, n: int = 5, missing: int = 1) -> Path:
    """An instant-ngp folder with distortion; the last ``missing`` listed images do not exist."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "images").mkdir()
    frames = []
    for i, e in enumerate(eyes(n)):
        m = gl_look_at(e)
        frames.append({"file_path": f"images/{i:04d}.jpg", "transform_matrix": m.tolist()})
        if i < n - missing:
            hit = render_sphere(m)[0]
            images.write_image(root / "images" / f"{i:04d}.jpg", np.where(hit[..., None], 0.5, 0.05).astype(np.float32))
    f = 0.5 * SIZE / math.tan(0.5 * FOV)
    meta = {"fl_x": f, "fl_y": f, "cx": SIZE / 2, "cy": SIZE / 2, "w": SIZE, "h": SIZE,
            "k1": 0.01, "k2": -0.002, "p1": 0.0005, "p2": -0.0003, "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    return root


# ---------------------------------------------------------------------- detection and readers
@pytest.mark.parametrize("maker, fmt", [(make_blender, "blender"), (make_nerfactor, "nerfactor"),
                                        (make_dtu, "dtu"), (make_ngp, "ngp")])
def test_formats_are_detected(tmp_path, maker, fmt):
    assert detect_format(maker(tmp_path / "d")) == fmt


def test_blender_cameras_put_the_sphere_where_the_alpha_is(tmp_path):
    src = read_source(make_blender(tmp_path / "b"))
    assert [v.split for v in src.views].count("val") == 2      # made from test: notes say so
    assert "val split" in src.notes[0]
    for v in src.views:
        alpha = load_view(v, v.camera, np.ones(3, np.float32))[..., 3]
        uv, z = v.camera.project(SPHERE_C[None])
        row, col = int(uv[0, 1]), int(uv[0, 0])
        assert alpha[row, col] == 1.0 and z[0] == pytest.approx(3.0)
        assert alpha[0, 0] == 0.0


def test_nerfactor_reader_finds_ground_truth(tmp_path):
    src = read_source(make_nerfactor(tmp_path / "n"))
    assert [v.split for v in src.views] == ["train"] * 5 + ["val"] * 2 + ["test"] * 2
    assert src.normalization == "gt_mesh" and src.gt_light.name == "light_16x32.exr"
    assert set(src.views[0].gt) == {"albedo", "normal", "depth"} and src.views[0].relit == {}
    assert set(src.views[-1].relit) == {"city"}


def test_nerfactor_accepts_list_matrices(tmp_path):
    root = make_nerfactor(tmp_path / "n", {"train": 1})
    meta = json.loads((root / "train_000" / "metadata.json").read_text())
    c2w = [float(x) for x in meta["cam_transform_mat"].split(",")]
    meta["cam_transform_mat"] = np.asarray(c2w).reshape(4, 4).tolist()
    (root / "train_000" / "metadata.json").write_text(json.dumps(meta))
    cam = read_source(root).views[0].camera
    np.testing.assert_allclose(cam.c2w[:3, 3], np.asarray(c2w).reshape(4, 4)[:3, 3])


def test_dtu_reader_matches_masks_by_index_and_skips_missing_images(tmp_path):
    src = read_source(make_dtu(tmp_path / "d"))
    assert len(src.views) == 4 and "4 of 6 cameras" in src.notes[0]
    assert [v.mask.name for v in src.views] == ["000.png", "001.png", "002.png", "003.png"]
    scale, center = src.given_normalization
    assert scale == pytest.approx(0.5) and np.allclose(center, SPHERE_C)
    for v in src.views:
        # world_mat's own projection (OpenCV pixel centres at 0) + 0.5 = the camera's projection
        P = np.load(tmp_path / "d" / "cameras_sphere.npz")[f"world_mat_{int(v.name)}"]
        h = P[:3] @ np.append(SPHERE_C + 0.1, 1.0)
        np.testing.assert_allclose(v.camera.project((SPHERE_C + 0.1)[None])[0][0], h[:2] / h[2] + 0.5, atol=1e-9)


def test_ngp_reader_skips_missing_images_and_keeps_distortion(tmp_path):
    src = read_source(make_ngp(tmp_path / "g"))
    assert len(src.views) == 4 and "1 of 5 listed images are missing" in src.notes[0]
    assert src.views[0].camera.distortion == (0.01, -0.002, 0.0005, -0.0003)


def test_fast_srgb_paths_equal_the_io_curves(tmp_path):
    codes = np.arange(256) / 255.0
    np.testing.assert_array_equal(decode_srgb(codes), images.srgb_to_linear(codes).astype(np.float32))
    x = np.random.default_rng(0).uniform(-0.1, 1.2, size=(64, 64, 4)).astype(np.float32)
    x[..., 3] = np.clip(x[..., 3], 0, 1)
    write_preview(tmp_path / "a.png", x)
    images.write_png(tmp_path / "b.png", x)
    np.testing.assert_array_equal(images.read_image(tmp_path / "a.png"), images.read_image(tmp_path / "b.png"))


# ---------------------------------------------------------------------- bad input
def _blender_json(root: Path, split: str = "train") -> dict:
    return json.loads((root / f"transforms_{split}.json").read_text())


def _set_blender_json(root: Path, meta: dict, split: str = "train") -> None:
    (root / f"transforms_{split}.json").write_text(json.dumps(meta))


def test_missing_json_key_is_named(tmp_path):
    root = make_blender(tmp_path / "b")
    meta = _blender_json(root)
    del meta["camera_angle_x"]
    _set_blender_json(root, meta)
    with pytest.raises(LtraceError, match="missing key 'camera_angle_x'"):
        read_source(root)
    meta = _blender_json(make_blender(tmp_path / "c"))
    del meta["frames"][2]["transform_matrix"]
    _set_blender_json(tmp_path / "c", meta)
    with pytest.raises(LtraceError, match="frame 2: missing key 'transform_matrix'"):
        read_source(tmp_path / "c")


def test_invalid_json_is_refused(tmp_path):
    root = make_blender(tmp_path / "b")
    (root / "transforms_train.json").write_text('{"frames": [')
    with pytest.raises(LtraceError, match="not valid JSON"):
        read_source(root)


@pytest.mark.parametrize("change, msg", [
    (lambda m: m.__setitem__((0, 0), float("nan")), "NaN"),
    (lambda m: m.__setitem__((0, 0), 1.5), "not orthonormal"),
])
def test_bad_matrix_in_json_is_refused(tmp_path, change, msg):
    root = make_blender(tmp_path / "b")
    meta = _blender_json(root)
    m = np.asarray(meta["frames"][1]["transform_matrix"])
    change(m)
    meta["frames"][1]["transform_matrix"] = m.tolist()
    _set_blender_json(root, meta)
    with pytest.raises(LtraceError, match=msg):
        read_source(root)


def test_nerfactor_short_matrix_is_refused(tmp_path):
    root = make_nerfactor(tmp_path / "n", {"train": 1})
    meta = json.loads((root / "train_000" / "metadata.json").read_text())
    meta["cam_transform_mat"] = "1,0,0,0,1"
    (root / "train_000" / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(LtraceError, match="16 numbers"):
        read_source(root)


def test_missing_mask_file_is_refused(tmp_path):
    root = make_dtu(tmp_path / "d")
    (root / "mask" / "002.png").unlink()
    with pytest.raises(LtraceError, match="missing mask for image 000002.png"):
        read_source(root)


def test_dtu_without_mask_folder_has_full_coverage(tmp_path):
    src = read_source(make_dtu(tmp_path / "d", with_masks=False))
    assert src.views[0].mask is None and "no mask/ folder" in src.notes[-1]


def test_empty_and_unknown_folders_and_formats(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(LtraceError, match="is empty"):
        read_source(tmp_path / "empty")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("hello")
    with pytest.raises(LtraceError, match="unknown dataset format"):
        read_source(tmp_path / "junk")
    with pytest.raises(LtraceError, match="unknown format 'colmap'"):
        read_source(make_blender(tmp_path / "b"), "colmap")
    with pytest.raises(LtraceError, match="does not exist"):
        read_source(tmp_path / "nowhere")


def test_all_ngp_images_missing_is_refused(tmp_path):
    with pytest.raises(LtraceError, match="none of the 3 listed images exist"):
        read_source(make_ngp(tmp_path / "g", n=3, missing=3))


def test_evenly_spaced_spans_the_whole_list():
    """A camera path's subset keeps its ends and its even stride; asking for more than there
    are gives every index once, and nothing gives nothing."""
    assert evenly_spaced(192, 8).tolist() == [0, 27, 55, 82, 109, 136, 164, 191]   # stride 191 / 7 = 27.3
    assert evenly_spaced(5, 9).tolist() == [0, 1, 2, 3, 4]
    assert evenly_spaced(7, 1).tolist() == [0]
    assert evenly_spaced(0, 4).size == 0 and evenly_spaced(4, 0).size == 0
