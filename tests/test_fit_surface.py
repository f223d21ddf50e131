"""fit-surface and extract-mesh stages end to end on a tiny analytic-sphere dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import neus_sphere_scene as scene
from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.neural import load_surface_sdf
from ltcli.workspace import Workspace
from stages import extract_mesh, fit_surface, ingest

TINY = {"field.sdf_resolutions": [12, 24], "field.color_resolutions": [12], "field.decoder_width": 16,
        "render.n_samples": 24, "render.n_importance": 24, "render.up_sample_steps": 2}


def _sphere_workspace(root) -> Workspace:
    """A workspace under ``root`` with the tiny sphere dataset (12 train views at 24 px) ingested."""
    scene.write_blender(root / "src", 12, 1, 8, 24)
    ws = Workspace(root / "ws")
    ingest.run(ws, {"path": str(root / "src")})
    return ws


@pytest.fixture(scope="module")
def sphere_ws(tmp_path_factory):
    return _sphere_workspace(tmp_path_factory.mktemp("sphere"))


def _norm(ws):
    n = Dataset.from_workspace(ws).normalization
    return float(n["scale"]), np.asarray(n["center"], np.float64)


def test_fit_surface_and_extract_mesh_recover_the_sphere(sphere_ws):
    torch.set_num_threads(1)
    art = fit_surface.run(sphere_ws, {"iters": 150, "batch_rays": 256, "val_every": 75, "test_views": 8,
                                      "overrides": TINY, "progress": False})
    m = art.metrics
    assert m["iters"] == 150 and m["wall_s"] > 0 and m["test_views"] == 8
    assert m["test_psnr"] > 20.0 and 0.5 < m["test_ssim"] <= 1.0
    for rel in ("model.pt", "checkpoint.pt", "curve.png", "val/step_000150.png", "config.json", "test/metrics.json"):
        assert (art.path / rel).is_file(), rel
    assert len(list((art.path / "test").glob("*.exr"))) == 8 == len(list((art.path / "test").glob("*.png")))
    scale, center = _norm(sphere_ws)
    c_n, r_n = (0 - center) * scale, scene.RADIUS * scale           # the true sphere, normalized frame
    sdf = load_surface_sdf(art.path)
    d = torch.nn.functional.normalize(torch.randn(2000, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    err = sdf(torch.from_numpy(c_n).float() + r_n * d).abs()
    # a pixel spans ~0.16 r in these 24 px views; after 150 steps s is ~50 and NeuS' finite-s bias
    # still holds the zero level ~0.07 r inside (measured); 0.1 r = 0.6 px
    assert float(err.mean()) < 0.1 * r_n
    again = fit_surface.run(sphere_ws, {"iters": 150, "batch_rays": 256, "val_every": 75, "test_views": 8,
                                        "overrides": TINY, "progress": False})
    assert again.path == art.path                                  # cache hit

    mesh_art = extract_mesh.run(sphere_ws, {"resolution": 48, "grid_resolution": 24, "original_units": True})
    mm = mesh_art.metrics
    assert mm["vertices"] > 100 and mm["chamfer_l1"] is None      # no GT mesh in this dataset
    import trimesh
    mesh = trimesh.load(mesh_art.path / "mesh.ply", force="mesh")
    r = np.linalg.norm(mesh.vertices - c_n, axis=1)
    assert np.median(np.abs(r - r_n)) < 0.1 * r_n                 # floaters aside
    orig = trimesh.load(mesh_art.path / "mesh_original.ply", force="mesh")
    assert np.median(np.abs(np.linalg.norm(orig.vertices, axis=1) - scene.RADIUS)) < 0.1 * scene.RADIUS
    grid = GridSDF(np.load(mesh_art.path / "sdf_grid.npy"), bound=1.0)
    x = torch.from_numpy(c_n).float() + 0.9 * r_n * d[:200]
    assert torch.allclose(grid(x), sdf(x), atol=0.1 * r_n)
    assert (mesh_art.path / "turntable.png").is_file()
    from ltcli.io.images import read_image
    views = read_image(mesh_art.path / "views.png")               # 4 of the 12 training views, 24 px each
    assert views.shape[:2] == (4 * 24, 3 * 24)
    seen_art = extract_mesh.run(sphere_ws, {"resolution": 48, "grid_resolution": 24, "min_views": 1})
    # 12 cameras from z = +0.9 to -0.7 of the view sphere: most of the surface is seen, not all
    assert 0.5 * mm["faces"] < seen_art.metrics["faces"] <= mm["faces"]
    one_art = extract_mesh.run(sphere_ws, {"resolution": 48, "grid_resolution": 24, "min_views": 1,
                                           "largest_component": True})
    one = trimesh.load(one_art.path / "mesh.ply", force="mesh")
    assert len(one.split(only_watertight=False)) == 1 and 0.5 * mm["faces"] < len(one.faces) <= seen_art.metrics["faces"]


def test_a_fit_with_cubic_voxels_loads_back_with_its_level_shapes_and_recovers_the_sphere(sphere_ws):
    """``field.cubic_cells`` through the stage: the saved model rebuilds levels shaped to the
    box (not R^3), and its SDF vanishes on the true sphere."""
    torch.set_num_threads(1)
    art = fit_surface.run(sphere_ws, {"iters": 150, "batch_rays": 256, "val_every": 0, "test_views": 1,
                                      "overrides": {**TINY, "field.cubic_cells": True, "field.sdf_resolutions": [12, 48]},
                                      "progress": False})
    sdf = load_surface_sdf(art.path)
    field = sdf.field                                                     # box 1.50 x 1.47 x 1.47
    assert field.cubic_cells and field.sdf_shapes[-1] == (49, 48, 48)
    ext = field.aabb[1] - field.aabb[0]
    edges = ext / (torch.tensor(field.sdf_shapes[-1]) - 1)
    assert float(edges.max() / edges.min()) < 1.05                        # cubic up to the rounding
    scale, center = _norm(sphere_ws)
    c_n, r_n = (0 - center) * scale, scene.RADIUS * scale
    d = torch.nn.functional.normalize(torch.randn(2000, 3, generator=torch.Generator().manual_seed(0)), dim=-1)
    assert float(sdf(torch.from_numpy(c_n).float() + r_n * d).abs().mean()) < 0.1 * r_n


def test_stage_resume_after_a_pause_matches_an_uninterrupted_run(sphere_ws, tmp_path):
    torch.set_num_threads(1)
    p = {"iters": 8, "batch_rays": 64, "val_every": 0, "test_views": 1, "seed": 3, "overrides": TINY,
         "progress": False}
    with pytest.raises(LtraceError, match="paused after step 3 of 8"):
        fit_surface.run(sphere_ws, {**p, "stop_after": 3})
    assert fit_surface.run is not None and not sphere_ws.versions("surface") or all(
        a.params["seed"] != 3 for a in sphere_ws.versions("surface"))    # nothing committed
    resumed = fit_surface.run(sphere_ws, {**p, "resume": True})
    fresh = fit_surface.run(sphere_ws, {**p, "force": True})
    a = torch.load(resumed.path / "model.pt", weights_only=False)["field"]
    b = torch.load(fresh.path / "model.pt", weights_only=False)["field"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed.metrics["iters"] == fresh.metrics["iters"] == 8


def test_the_test_curve_scores_the_model_saved_at_each_validation(sphere_ws):
    """``test_curve``: each validation saves the model's exact state (the paused run's checkpoint
    at that step), and after the fit the test views are scored on each saved state; the last is
    the final model, so its score is the stage's test score."""
    torch.set_num_threads(1)
    p = {"iters": 40, "batch_rays": 128, "val_every": 20, "test_views": 2, "seed": 4, "test_curve": True,
         "overrides": TINY, "progress": False}
    with pytest.raises(LtraceError, match="paused after step 20 of 40"):
        fit_surface.run(sphere_ws, {**p, "stop_after": 20})
    snap = list((sphere_ws.root / "surface" / ".resume").glob("*/snapshots/step_000020.pt"))
    assert len(snap) == 1
    saved = torch.load(snap[0], weights_only=False)
    paused = torch.load(snap[0].parent.parent / "checkpoint.pt", weights_only=False)
    assert saved["step"] == paused["step"] == 20 and saved["wall_s"] <= paused["wall_s"]
    assert saved["model"].keys() == paused["model"].keys()
    assert all(torch.equal(saved["model"][k], paused["model"][k]) for k in saved["model"])
    art = fit_surface.run(sphere_ws, {**p, "resume": True})
    curve = art.metrics["test_curve"]
    history = json.loads((art.path / "history.json").read_text())
    # step 12: the growth gate's check before the 24^3 level
    assert [c["step"] for c in curve] == [h["step"] for h in history if "val_psnr" in h] == [12, 20, 40]
    assert [c["wall_s"] for c in curve] == sorted({c["wall_s"] for c in curve})     # strictly increasing
    assert all(c["test_views"] == 2 for c in curve)
    test_names = [v.name for v in Dataset.from_workspace(sphere_ws).split("test")]
    scored = [m["view"] for m in json.loads((art.path / "test" / "metrics.json").read_text())]
    assert len(test_names) == 8 and scored == [test_names[0], test_names[-1]]    # the split's ends, not its start
    assert curve[-1]["test_psnr"] == art.metrics["test_psnr"] and curve[-1]["test_ssim"] == art.metrics["test_ssim"]
    assert len({c["test_psnr"] for c in curve}) == 3
    assert json.loads((art.path / "test_curve.json").read_text()) == curve
    assert not snap[0].parent.exists()                              # the states go with the resume folder
    with pytest.raises(LtraceError, match="test_curve must be true or false"):
        fit_surface.run(sphere_ws, {**p, "test_curve": "yes"})
    plain = fit_surface.run(sphere_ws, {**p, "test_curve": False})
    assert "test_curve" not in plain.metrics and not (plain.path / "test_curve.json").exists()


def test_paper_preset_runs_end_to_end_on_a_tiny_scene(sphere_ws):
    torch.set_num_threads(2)
    art = fit_surface.run(sphere_ws, {"preset": "paper", "iters": 2, "batch_rays": 16, "val_every": 0,
                                      "test_views": 1, "progress": False,
                                      "overrides": {"render.n_samples": 16, "render.n_importance": 16}})
    cfg = json.loads((art.path / "config.json").read_text())
    assert cfg["field"]["kind"] == "mlp" and cfg["field"]["mlp_width"] == 256 and cfg["field"]["mlp_layers"] == 8
    assert art.metrics["iters"] == 2 and art.metrics["test_psnr"] is not None
    mesh_art = extract_mesh.run(sphere_ws, {"resolution": 16, "grid_resolution": 8, "colors": False,
                                            "from": art.ref})
    assert mesh_art.metrics["faces"] > 0


def test_bad_parameters_are_one_line_errors(sphere_ws):
    with pytest.raises(LtraceError, match="unknown preset"):
        fit_surface.run(sphere_ws, {"preset": "turbo"})
    with pytest.raises(LtraceError, match="unknown override"):
        fit_surface.run(sphere_ws, {"overrides": {"field.nope": 1}, "iters": 1})
    with pytest.raises(LtraceError, match="ply, obj or glb"):
        extract_mesh.run(sphere_ws, {"format": "stl"})
    with pytest.raises(LtraceError, match="--smooth must be >= 0"):
        extract_mesh.run(sphere_ws, {"smooth": "wide"})
    with pytest.raises(LtraceError, match="--bilateral / --bilateral-sigma: .*normal_passes must be an integer"):
        extract_mesh.run(sphere_ws, {"bilateral_passes": -1})
    with pytest.raises(LtraceError, match="--bilateral / --bilateral-sigma: .*normal_sigma must be > 0"):
        extract_mesh.run(sphere_ws, {"bilateral_sigma": 0})
    with pytest.raises(LtraceError, match="--min-views must be an integer"):
        extract_mesh.run(sphere_ws, {"min_views": 1.5})


def test_cli_bad_options_exit_2_with_one_line(sphere_ws):
    import subprocess
    import sys
    from pathlib import Path

    exe = [str(Path(sys.executable).parent / "ltrace")]
    for args, msg in ((["fit-surface", str(sphere_ws.root), "--preset", "turbo"], "unknown preset"),
                      (["extract-mesh", str(sphere_ws.root), "--format", "stl"], "ply, obj or glb")):
        r = subprocess.run(exe + args, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert r.stderr.strip().count("\n") == 0 and msg in r.stderr and r.stderr.startswith("error: ")


def test_a_changed_preset_definition_is_not_a_cache_hit(sphere_ws, monkeypatch):
    """The cache key holds the preset's contents, not only its name: a fit made before the
    preset changed is not returned for the changed one (nor resumed into it)."""
    torch.set_num_threads(1)
    p = {"iters": 4, "batch_rays": 64, "val_every": 0, "test_views": 1, "seed": 5, "overrides": TINY,
         "progress": False}
    first = fit_surface.run(sphere_ws, p)
    assert fit_surface.run(sphere_ws, p).path == first.path
    original = fit_surface.preset

    def changed(name):
        cfg = original(name)
        cfg.eikonal_weight *= 2.0
        return cfg

    monkeypatch.setattr(fit_surface, "preset", changed)
    second = fit_surface.run(sphere_ws, p)
    assert second.path != first.path and second.params == first.params
    assert json.loads((second.path / "config.json").read_text())["eikonal_weight"] == 2.0 * json.loads(
        (first.path / "config.json").read_text())["eikonal_weight"]


def test_the_color_loss_covers_the_masks_of_uncomposited_photos_unless_overridden():
    views = scene.views(3, 16)
    photo = scene.views(3, 16)
    for v in photo:                                  # a dark backdrop outside the mask, as DTU's photos
        v.rgb[v.alpha < 0.5] = 0.05
    cams = scene.cameras(3, 16)
    bg = np.ones(3, np.float32)
    assert fit_surface._composited(views, bg) and not fit_surface._composited(photo, bg)
    p = {"preset": "fast", "iters": None, "batch_rays": None, "val_every": None, "seed": 0, "overrides": {}}
    assert fit_surface.build_config(p, views, cams, True).color_loss_on == "all"
    assert fit_surface.build_config(p, photo, cams, False).color_loss_on == "mask"
    forced = {**p, "overrides": {"color_loss_on": "all"}}
    assert fit_surface.build_config(forced, photo, cams, False).color_loss_on == "all"


def test_bench_surface_visibility_traces_the_fitted_sphere_and_its_grid_from_the_same_points(tmp_path):
    """``ltrace bench surface-visibility`` on the fitted sphere (a workspace of its own: the bench
    takes the newest surface): the points are camera-ray hits on the sphere, both tracers trace
    the same pairs, and the field and the grid sampled from it (48^3 here) make the same
    decisions on nearly every pair."""
    from ltcli.tracing.surface_bench import SurfaceBenchConfig, bench_workspace, surface_points

    torch.set_num_threads(1)
    sphere_ws = _sphere_workspace(tmp_path)
    fit_surface.run(sphere_ws, {"iters": 150, "batch_rays": 256, "val_every": 75, "test_views": 8,
                                "overrides": TINY, "progress": False})
    mesh_art = extract_mesh.run(sphere_ws, {"resolution": 48, "grid_resolution": 48})
    cfg = SurfaceBenchConfig(views=2, downscale=1, lights=(8, 16))
    surface, grid = bench_workspace(sphere_ws, cfg)
    assert (surface["sdf"], surface["tracer"], grid["sdf"], grid["tracer"]) == ("surface", "torch", "grid", "numba")
    assert surface["mesh"] == mesh_art.ref and grid["grid_res"] == 48
    assert surface["points"] == grid["points"] > 100 and surface["rays"] == grid["rays"] > 0
    assert set(surface["agree"]) == {"mesh"}                           # no GT mesh in this dataset
    assert surface["agree_with"]["grid"] == grid["agree_with"]["surface"] > 0.98   # measured 0.9905
    scale, center = _norm(sphere_ws)
    pts, _ = surface_points(GridSDF.load(mesh_art.path), Dataset.from_workspace(sphere_ws), cfg)
    r = np.linalg.norm(pts - (0 - center) * scale, axis=1)
    assert np.median(np.abs(r - scene.RADIUS * scale)) < 0.05 * scene.RADIUS * scale      # floaters aside
    with pytest.raises(LtraceError, match="missing sdf_grid.npy"):
        GridSDF.load(sphere_ws.root)
