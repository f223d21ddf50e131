"""`ingest` end to end on tiny hand-made folders of an analytic sphere (builders in test_readers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from test_readers import SIZE, SPHERE_C, SPHERE_R, make_blender, make_dtu, make_nerfactor, make_ngp, render_sphere

from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.io import exr, images, meshes
from ltcli.workspace import Workspace
from stages import ingest

LTRACE = [sys.executable, "-m", "ltcli.cli"]


def _ingest(tmp_path: Path, src: Path, **params) -> Dataset:
    return Dataset(ingest.run(Workspace(tmp_path / "ws"), {"path": str(src), **params}))


def _no_artifact(ws: Path) -> bool:
    d = ws / "dataset"
    return not d.exists() or not any(p.name.startswith("v") or p.name.startswith(".tmp") for p in d.iterdir())


def _sphere_in_normalized_frame(ds: Dataset) -> tuple[np.ndarray, float]:
    n = ds.normalization
    return (SPHERE_C - np.asarray(n["center"])) * n["scale"], SPHERE_R * n["scale"]


def test_blender_ingest_writes_linear_composited_images_and_a_tight_unit_sphere(tmp_path):
    src = make_blender(tmp_path / "b")
    ds = _ingest(tmp_path, src, background="white")
    assert [len(ds.split(s)) for s in ("train", "val", "test")] == [6, 2, 1]
    assert ds.metrics["normalization"] == "visual_hull" and ds.metrics["width"] == SIZE
    c, r = _sphere_in_normalized_frame(ds)
    assert np.linalg.norm(c) + r <= 1.0 and r > 0.6          # inside, and not loose
    want_fg = images.srgb_to_linear(np.array([0.8, 0.4, 0.2]))
    frames = json.loads((src / "transforms_train.json").read_text())["frames"]
    for i, v in enumerate(ds.split("train")):
        hit = render_sphere(np.asarray(frames[i]["transform_matrix"]))[0]
        rgba = v.rgba()
        np.testing.assert_array_equal(rgba[..., 3], hit.astype(np.float32))
        np.testing.assert_allclose(rgba[hit][:, :3], np.broadcast_to(want_fg, (hit.sum(), 3)), rtol=1e-3)
        np.testing.assert_array_equal(rgba[~hit][:, :3], 1.0)
        # the stored camera sees the sphere centre where the source camera did
        uv, _ = v.camera.project(c[None])
        assert hit[int(uv[0, 1]), int(uv[0, 0])]
        assert (ds.root / f"images/{v.name}.png").is_file()
    assert (ds.root / "contact_sheet.png").is_file()
    assert ds.gt_mesh_path is None and ds.view(ds.views[0].name).gt("albedo") is None


def test_black_background_and_downscale(tmp_path):
    src = make_blender(tmp_path / "b", {"train": 4})
    ds = _ingest(tmp_path, src, background="black", downscale=2)
    v = ds.views[0]
    assert (v.camera.width, v.camera.height) == (SIZE // 2, SIZE // 2)
    hit = render_sphere(np.asarray(json.loads((src / "transforms_train.json").read_text())["frames"][0]["transform_matrix"]))[0]
    want = hit.reshape(SIZE // 2, 2, SIZE // 2, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(v.alpha(), want, atol=1e-3)
    np.testing.assert_array_equal(v.rgb()[want == 0], 0.0)
    assert np.all(ds.background == 0.0)


def test_cache_hit_force_and_changed_params(tmp_path):
    src = make_blender(tmp_path / "b", {"train": 3})
    ws = Workspace(tmp_path / "ws")
    a = ingest.run(ws, {"path": str(src)})
    assert ingest.run(ws, {"path": str(src)}).version == a.version           # cache hit
    assert Dataset.from_workspace(ws).artifact.version == a.version
    assert ingest.run(ws, {"path": str(src), "force": True}).version == "v002"
    assert ingest.run(ws, {"path": str(src), "max_views": 2}).metrics["views"] == 2
    (src / "train" / "r_0.png").touch()                                        # changed source: re-ingest
    os.utime(src / "train" / "r_0.png", (1, 1))
    assert ingest.run(ws, {"path": str(src)}).version == "v004"
    assert Dataset.from_workspace(ws, "dataset/v003").metrics["views"] == 2


def test_nerfactor_ingest_moves_ground_truth_into_the_normalized_frame(tmp_path):
    ds = _ingest(tmp_path, make_nerfactor(tmp_path / "n"))
    s = ds.normalization["scale"]
    assert ds.metrics["normalization"] == "gt_mesh" and ds.metrics["has_gt_mesh"]
    mesh = meshes.load_mesh(ds.gt_mesh_path)
    assert np.linalg.norm(mesh.vertices, axis=1).max() == pytest.approx(1.0, abs=1e-6)
    assert s == pytest.approx(1.0 / SPHERE_R, rel=1e-3)
    light = exr.read_rgb_exr(ds.gt_light_path)
    assert light.shape == (16, 32, 3) and light[3, 7].tolist() == [5.0, 4.0, 3.0]
    assert exr.read_rgb_exr(ds.gt_probe_path).shape == (64, 128, 3)
    exrs = list(ds.root.rglob("*.exr"))
    assert len(exrs) == 9 * 4 + 4 + 2 and all(p.with_suffix(".png").is_file() for p in exrs)   # a preview beside each
    assert json.loads(ds.gt_material_path.read_text()) == {"roughness": 0.3}
    for v in ds.views:
        meta = json.loads((tmp_path / "n" / v.name / "metadata.json").read_text())
        c2w = np.array([float(x) for x in meta["cam_transform_mat"].split(",")]).reshape(4, 4)
        hit, nrm, depth = render_sphere(c2w)
        np.testing.assert_allclose(v.gt("normal")[hit], nrm[hit], atol=2.5 / 255)
        np.testing.assert_allclose(v.gt("depth"), depth * s, rtol=1e-6)
        np.testing.assert_allclose(v.gt("albedo")[hit], images.srgb_to_linear(0.6), rtol=1e-5)
        assert v.relit_probes() == ([] if v.split == "train" else ["city"])
        if v.split != "train":
            relit = v.relit("city")          # composited on the white background like rgb()
            np.testing.assert_allclose(relit[hit], np.broadcast_to(images.srgb_to_linear(np.round(np.array([0.1, 0.2, 0.9]) * 255) / 255),
                                                                   (hit.sum(), 3)), rtol=1e-5)
            np.testing.assert_array_equal(relit[~hit], 1.0)


def test_dtu_ingest_uses_scale_mat(tmp_path):
    ds = _ingest(tmp_path, make_dtu(tmp_path / "d"))
    assert ds.metrics["normalization"] == "given" and ds.normalization["scale"] == pytest.approx(0.5)
    c, r = _sphere_in_normalized_frame(ds)
    np.testing.assert_allclose(c, 0.0, atol=1e-12)
    assert r == pytest.approx(0.25)
    for v in ds.views:
        uv, _ = v.camera.project(np.zeros((1, 3)))
        np.testing.assert_allclose(uv[0], [SIZE / 2, SIZE / 2], atol=1e-6)   # cameras look at the centre
        assert v.alpha()[SIZE // 2, SIZE // 2] == 1.0 and v.alpha()[0, 0] == 0.0
    assert sum(len(ds.split(s)) for s in ("train", "val", "test")) == 4


def test_holdout_sets_the_seeded_split_and_leaves_the_default_key_alone(tmp_path):
    src = make_dtu(tmp_path / "src", n_images=6, n_cams=6)
    ws = Workspace(tmp_path / "ws")
    default = Dataset(ingest.run(ws, {"path": str(src)}))
    assert [len(default.split(s)) for s in ("train", "val", "test")] == [4, 1, 1]
    assert "holdout" not in default.params                     # datasets ingested before it stay current
    assert ingest.run(ws, {"path": str(src), "holdout": None}).path == default.artifact.path   # a cache hit
    same = _ingest(tmp_path / "k1", src, holdout=1)                         # the default's count: the same views
    assert {s: [v.name for v in same.split(s)] for s in ("val", "test")} == \
        {s: [v.name for v in default.split(s)] for s in ("val", "test")}
    every = _ingest(tmp_path / "k0", src, holdout=0)
    assert [len(every.split(s)) for s in ("train", "val", "test")] == [6, 0, 0]
    two = _ingest(tmp_path / "k2", src, holdout=2)
    assert [len(two.split(s)) for s in ("train", "val", "test")] == [2, 2, 2]
    with pytest.raises(LtraceError, match="holdout 3: must be 0 to 2 for 6 views"):
        _ingest(tmp_path / "k3", src, holdout=3)
    assert _no_artifact(tmp_path / "k3" / "ws")
    thinned = _ingest(tmp_path / "k1m4", src, holdout=1, max_views=4)                # counted after --max-views
    assert [len(thinned.split(s)) for s in ("train", "val", "test")] == [2, 1, 1]


def test_ngp_ingest_keeps_distortion_and_places_the_sphere(tmp_path):
    ds = _ingest(tmp_path, make_ngp(tmp_path / "g"))
    assert ds.metrics["distorted"] and ds.metrics["views"] == 4 and ds.metrics["notes"]
    c, _ = _sphere_in_normalized_frame(ds)
    assert np.linalg.norm(c) < 1e-6                     # every axis passes through the centre
    assert all(np.linalg.norm(v.camera.center) > 1.0 for v in ds.views)


def test_builtin_calls_the_synth_library_or_says_it_is_missing(tmp_path, monkeypatch):
    folder = make_nerfactor(tmp_path / "n", {"train": 2})
    fake = types.ModuleType("ltcli.synth")
    monkeypatch.setitem(sys.modules, "ltcli.synth", fake)
    with pytest.raises(LtraceError, match="built-in scenes need the synthetic renderer"):
        ingest.run(Workspace(tmp_path / "ws"), {"path": "builtin:blocks"})
    fake.ensure_builtin = lambda name: folder if name == "blocks" else None  # type: ignore[attr-defined]
    art = ingest.run(Workspace(tmp_path / "ws"), {"path": "builtin:blocks"})
    assert art.params["path"] == "builtin:blocks" and art.metrics["format"] == "nerfactor"


def test_truncated_png_exr_and_mismatched_images_leave_no_artifact(tmp_path):
    src = make_blender(tmp_path / "b", {"train": 3})
    png = src / "train" / "r_1.png"
    png.write_bytes(png.read_bytes()[:60])
    with pytest.raises(LtraceError, match="r_1.png"):
        ingest.run(Workspace(tmp_path / "ws"), {"path": str(src)})
    assert _no_artifact(tmp_path / "ws")
    src2 = make_blender(tmp_path / "b2", {"train": 3})
    images.write_png(src2 / "train" / "r_2.png", np.zeros((SIZE, SIZE + 4, 4), np.float32))
    with pytest.raises(LtraceError, match=f"is {SIZE + 4}x{SIZE}, expected {SIZE}x{SIZE}"):
        ingest.run(Workspace(tmp_path / "ws2"), {"path": str(src2)})
    assert _no_artifact(tmp_path / "ws2")
    src3 = make_nerfactor(tmp_path / "n", {"train": 2})
    exr.write_rgb_exr(src3 / "train_001" / "albedo.exr", np.full((SIZE, SIZE, 3), 0.5, np.float32), preview=False)
    blob = (src3 / "train_001" / "albedo.exr").read_bytes()
    (src3 / "train_001" / "albedo.exr").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(LtraceError, match="albedo.exr"):
        ingest.run(Workspace(tmp_path / "ws3"), {"path": str(src3)})
    assert _no_artifact(tmp_path / "ws3")


@pytest.mark.parametrize("params, msg", [
    ({"background": "green"}, "--background must be white or black"),
    ({"downscale": 0}, "--downscale must be"),
    ({"max_views": 0}, "--max-views must be"),
    ({"format": "dtu"}, "cannot read"),
    ({"colour": 1}, "unknown parameters"),
    ({"holdout": -1}, "--holdout must be an integer >= 0"),
    ({"holdout": True}, "--holdout must be an integer >= 0"),
    ({"path": "builtin:blocks", "holdout": 1}, "built-in scenes have their own"),
    ({"holdout": 1}, "--holdout applies to formats without splits"),
])
def test_bad_params_are_refused(tmp_path, params, msg):
    src = make_blender(tmp_path / "b", {"train": 2})
    with pytest.raises(LtraceError, match=msg):
        ingest.run(Workspace(tmp_path / "ws"), {"path": str(src), **params})
    assert _no_artifact(tmp_path / "ws")


def _cli(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, LTRACE_RUNS=str(tmp_path / "runs"))
    return subprocess.run(LTRACE + args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


def test_cli_ingest_end_to_end_and_one_line_errors(tmp_path):
    src = make_blender(tmp_path / "tiny", {"train": 3, "test": 2})
    r = _cli(["ingest", str(src), "--max-views", "4"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "4 views (train 2, val 1, test 1)" in r.stdout and "note:" in r.stdout   # evenly spaced: every split keeps views
    ws = tmp_path / "runs" / "tiny"
    assert (ws / "dataset" / "v001" / "manifest.json").is_file()
    (tmp_path / "empty").mkdir()
    bad = _cli(["ingest", str(tmp_path / "empty"), "--workspace", str(tmp_path / "w2")], tmp_path)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert bad.stderr.startswith("error: dataset folder") and "is empty" in bad.stderr
    assert _no_artifact(tmp_path / "w2")
    png = src / "train" / "r_1.png"
    png.write_bytes(png.read_bytes()[:60])
    trunc = _cli(["ingest", str(src), "--force"], tmp_path)
    # a truncated PNG is caught before libpng sees it, so ltrace's line is the only one
    assert trunc.returncode == 2 and trunc.stderr.strip().count("\n") == 0
    assert trunc.stderr.startswith("error: cannot read image")
    assert "Traceback" not in trunc.stderr
    assert sorted(p.name for p in (ws / "dataset").iterdir() if not p.name.startswith(".lock")) == ["v001"]
