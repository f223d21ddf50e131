"""``synth`` datasets: every file present, albedo.png == Mitsuba's albedo AOV, the GT mesh
projected through the written cameras matches the alpha silhouette, the NeRFactor reader
ingests the folder, the builtin cache, the CLI's one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from ltcli import rays
from ltcli.datasets import detect_format, read_source
from ltcli.errors import LtraceError
from ltcli.io import exr, images
from ltcli.paths import data_root
from ltcli.synth import SynthOptions, cache, scenes, sky, synthesize
from ltcli.synth.render import Renderer
from ltcli.synth.views import View
from ltcli.synth.writer import render_seed

RES, VIEWS, EVAL, OLAT, SPP = 32, 8, 2, 2, 64
PROBES = ("dim", "sky")


@pytest.fixture(scope="module")
def probe_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("probes")
    exr.write_rgb_exr(d / "dim.exr", sky.constant_probe(0.3, 16, 32), preview=False)
    exr.write_rgb_exr(d / "sky.exr", sky.procedural_sky(64, 128), preview=False)
    return d


@pytest.fixture(scope="module")
def datasets(tmp_path_factory, probe_dir) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synth")
    return {name: synthesize(root / name, SynthOptions(scene=name, views=VIEWS, eval_views=EVAL, res=RES, spp=SPP,
                                                       test_probes=str(probe_dir), olat=OLAT), progress=False)
            for name in scenes.BUILTIN}


def _views(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name != "gt")


@pytest.mark.parametrize("name", list(scenes.BUILTIN))
def test_every_file_is_written(datasets, name):
    root = datasets[name]
    names = [p.name for p in _views(root)]
    assert names == [f"test_{i:03d}" for i in range(EVAL)] + [f"train_{i:03d}" for i in range(VIEWS)] + \
        [f"val_{i:03d}" for i in range(EVAL)]
    info = json.loads((root / "synth.json").read_text())
    assert info["variant"] in ("llvm_ad_rgb", "scalar_rgb") and info["max_depth"] == 5 and info["spp"] == SPP
    olat = [f"olat_{o['index']}" for o in info["olat"]]
    assert len(olat) == OLAT
    for d in _views(root):
        stems = ["rgba", "albedo", "normal", "depth"]
        if not d.name.startswith("train"):
            stems += [f"rgba_{p}" for p in (*PROBES, *olat)]
        for stem in stems:
            for ext in (".exr", ".png"):
                assert (d / f"{stem}{ext}").is_file(), d / f"{stem}{ext}"
        meta = json.loads((d / "metadata.json").read_text())
        assert len(meta["cam_transform_mat"].split(",")) == 16
        assert meta["imh"] == meta["imw"] == RES and meta["variant"] == info["variant"]
        rgba = images.read_image(d / "rgba.png")
        assert rgba.shape == (RES, RES, 4) and rgba[..., 3].max() == 1.0 and rgba[..., 3].min() == 0.0
        # EXR and PNG hold the same straight-alpha image
        hdr = exr.read_rgb_exr(d / "rgba.exr")
        assert np.abs(images.linear_to_srgb(np.clip(hdr[..., :3], 0, 1)) - rgba[..., :3]).max() < 1.5 / 255
    for f in ("mesh.ply", "light.exr", "light_16x32.exr", "material.json"):
        assert (root / "gt" / f).is_file()
    mesh = trimesh.load(root / "gt" / "mesh.ply", process=False)
    assert mesh.is_watertight and np.linalg.norm(mesh.vertices, axis=1).max() < 1.0
    light = exr.read_rgb_exr(root / "gt" / "light_16x32.exr")
    assert light.shape == (16, 32, 3)
    mat = json.loads((root / "gt" / "material.json").read_text())
    lo, hi = mat["albedo_range"]
    assert 0.03 <= lo < hi <= 0.8 and len({p["roughness"] for p in mat["parts"]}) > 1


def test_albedo_png_equals_mitsuba_albedo_aov(datasets):
    """Re-render the albedo AOV for each written camera (parsed back from metadata.json) and
    compare with albedo.png: equal up to 8-bit sRGB quantization."""
    root = datasets["blocks"]
    renderer = Renderer(scenes.builtin("blocks"), spp=SPP)
    probe = sky.procedural_sky()
    for i, d in enumerate(sorted(root.glob("train_*"))[:3]):
        meta = json.loads((d / "metadata.json").read_text())
        c2w_gl = np.array([float(x) for x in meta["cam_transform_mat"].split(",")]).reshape(4, 4)
        view = View(d.name, "train", c2w_gl @ np.diag([1.0, -1.0, -1.0, 1.0]), meta["imw"], meta["cam_angle_x"])
        frame = renderer.render(view, probe, aovs=True, seed=render_seed(0, 0, i))
        png = images.read_image(d / "albedo.png")
        a = frame.aov_alpha
        assert np.abs(png[..., 3] - a).max() <= 0.5 / 255 + 1e-6
        cov = a > 0.02
        aov = frame.albedo[cov] / a[cov][:, None]
        assert np.abs(png[..., :3][cov] - images.linear_to_srgb(aov)).max() <= 0.5 / 255 + 1e-5
        assert not np.any(png[..., :3][~cov] > 0)


@pytest.mark.parametrize("name", list(scenes.BUILTIN))
def test_gt_mesh_silhouette_matches_alpha(datasets, name):
    """Rays through 16x16 sub-pixel positions of each camera (as the NeRFactor reader builds it)
    against gt/mesh.ply give the mesh's pixel coverage; soft IoU with the rendered alpha >= 0.98.
    (Measured at 32 px, 64 spp: min 0.983 blocks, 0.985 thin, 0.989 glossy; shifting the mesh
    coverage by one pixel drops it to 0.84 / 0.74 / 0.84. The gap is sampling noise: thin reaches
    0.992 at 256 spp.)"""
    root = datasets[name]
    assert detect_format(root) == "nerfactor"
    scene = read_source(root)
    mesh = trimesh.load(root / "gt" / "mesh.ply", process=False)
    assert scene.gt_mesh is not None
    k = 16
    sub = (np.arange(k) + 0.5) / k
    ij = np.stack(np.meshgrid(np.arange(RES), np.arange(RES), indexing="xy"), -1).reshape(-1, 1, 2)
    offsets = np.stack(np.meshgrid(sub, sub, indexing="xy"), -1).reshape(1, -1, 2)
    pixels = (ij + offsets).reshape(-1, 2)
    for view in scene.views:
        o, dirs = rays.camera_rays(view.camera, pixels)
        hit = mesh.ray.intersects_any(o, dirs).reshape(RES, RES, k * k).mean(-1)
        alpha = images.read_image(view.image)[..., 3]
        iou = np.minimum(hit, alpha).sum() / np.maximum(hit, alpha).sum()
        assert iou >= 0.98, f"{name} {view.name}: silhouette IoU {iou:.4f}"


def test_direct_only_and_user_mesh(tmp_path):
    """A closed user mesh (written here, Y-up) under a user probe is normalized into the unit
    sphere and rendered with one bounce; its gt mesh is the normalized one, gt light the probe."""
    src = trimesh.creation.box([2.0, 4.0, 1.0])
    src.apply_translation([5.0, 7.0, -3.0])
    src.export(tmp_path / "box.obj")
    probe = np.ones((32, 64, 3), np.float32) * np.array([0.2, 0.4, 0.6], np.float32)
    exr.write_rgb_exr(tmp_path / "flat.exr", probe, preview=False)
    out = synthesize(tmp_path / "ds", SynthOptions(scene=None, mesh=str(tmp_path / "box.obj"), views=2, eval_views=1,
                                                   res=16, spp=4, olat=0, direct_only=True,
                                                   probe=str(tmp_path / "flat.exr")), progress=False)
    info = json.loads((out / "synth.json").read_text())
    assert info["max_depth"] == 2 and info["watertight"] and info["scene"] == "box" and info["envmap"] == "flat"
    assert np.allclose(exr.read_rgb_exr(out / "gt" / "light_16x32.exr"), [0.2, 0.4, 0.6], atol=1e-6)
    m = trimesh.load(out / "gt" / "mesh.ply", process=False)
    assert np.linalg.norm(m.vertices, axis=1).max() == pytest.approx(scenes.RADIUS, rel=1e-5)
    ext = m.bounds[1] - m.bounds[0]
    assert ext[2] == pytest.approx(ext.max())              # the 4-long Y axis now points up (+Z)
    to_world = np.array(json.loads((out / "gt" / "material.json").read_text())["to_world"])
    mapped = (np.c_[src.vertices, np.ones(len(src.vertices))] @ to_world.T)[:, :3]
    nearest = np.linalg.norm(mapped[:, None] - m.vertices[None], axis=-1).min(axis=1)
    assert nearest.max() < 1e-6                             # to_world maps the source corners onto the gt mesh
    assert mapped[np.argmax(src.vertices[:, 1]), 2] == pytest.approx(m.bounds[1, 2])   # source +Y -> world +Z


def test_bad_input_is_a_one_line_error(tmp_path):
    with pytest.raises(LtraceError, match="unknown built-in scene"):
        synthesize(tmp_path / "a", SynthOptions(scene="nope"))
    with pytest.raises(LtraceError, match="exactly one"):
        synthesize(tmp_path / "a", SynthOptions(scene="blocks", mesh="x.obj"))
    with pytest.raises(LtraceError, match="power of 4"):
        synthesize(tmp_path / "a", SynthOptions(spp=32))
    with pytest.raises(LtraceError, match="--test-probes"):
        synthesize(tmp_path / "a", SynthOptions(views=1, eval_views=1, res=8, spp=1, test_probes=str(tmp_path)))
    assert not (tmp_path / "a").exists() and not list(tmp_path.glob(".a.tmp-*"))
    proc = subprocess.run([sys.executable, "-m", "ltcli.cli", "synth", str(tmp_path / "b"), "--res", "2"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip() == "error: --res must be >= 8, got 2"


def test_ensure_builtin_caches_by_options(tmp_path, monkeypatch):
    monkeypatch.setenv("LTRACE_CACHE", str(tmp_path))
    kw = dict(views=1, eval_views=1, res=8, spp=4, olat=1, progress=False)
    a = cache.ensure_builtin("glossy", **kw)
    assert a.parent == tmp_path / "builtin" and a.name.startswith("glossy-")
    stamp = (a / "synth.json").stat().st_mtime_ns
    assert cache.ensure_builtin("glossy", **kw) == a and (a / "synth.json").stat().st_mtime_ns == stamp
    b = cache.ensure_builtin("glossy", **{**kw, "seed": 1})
    assert b != a and (b / "synth.json").is_file()
    options = cache.builtin_options("glossy", views=1, eval_views=1, res=8, spp=4, olat=1)
    key = cache.cache_key(options)
    assert a.name == f"glossy-{key}"
    monkeypatch.setattr(cache, "_code_digest", lambda: "changed renderer")
    assert cache.cache_key(options) != key                  # new rendering code: not a cache hit


def test_contact_sheet_tiles_are_the_views(datasets, tmp_path):
    from ltcli.synth.sheet import BACKGROUND, GAP, contact_sheet

    root = datasets["glossy"]
    contact_sheet(root, tmp_path / "sheet.png")
    sheet = images.read_image(tmp_path / "sheet.png")
    assert sheet.shape == (2 * RES + 3 * GAP, 6 * RES + 7 * GAP, 3)
    view = images.read_image(root / "train_000" / "rgba.png")
    a = view[..., 3:]
    expected = images.linear_to_srgb(a * images.srgb_to_linear(view[..., :3]) + (1 - a) * BACKGROUND)
    assert np.abs(sheet[GAP:GAP + RES, GAP:GAP + RES] - expected).max() <= 1 / 255 + 1e-6


BUNNY = data_root() / "meshes" / "stanford-bunny.obj"


@pytest.mark.data
@pytest.mark.skipif(not BUNNY.is_file(), reason="needs $LTRACE_DATA/meshes/stanford-bunny.obj")
def test_open_scanned_mesh_renders_and_says_it_is_open(tmp_path):
    """The Stanford bunny is open at its base: it is rendered anyway and recorded as not watertight."""
    out = synthesize(tmp_path / "bunny", SynthOptions(scene=None, mesh=str(BUNNY), views=1, eval_views=1, res=16,
                                                      spp=4, olat=0), progress=False)
    info = json.loads((out / "synth.json").read_text())
    assert info["watertight"] is False
    m = trimesh.load(out / "gt" / "mesh.ply", process=False)
    assert np.linalg.norm(m.vertices, axis=1).max() == pytest.approx(scenes.RADIUS, rel=1e-5)
    assert images.read_image(out / "train_000" / "rgba.png")[..., 3].max() == 1.0
