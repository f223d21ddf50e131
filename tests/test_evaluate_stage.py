"""``stages/evaluate.py`` on a tiny NeRFactor-layout scene with hand-made relight artifacts whose
errors are known in closed form (sRGB offset -> PSNR, per-channel scale -> alignment)."""

import json
import math

import numpy as np
import pytest

from ltcli.errors import LtraceError
from ltcli.evaluation import tables
from ltcli.io import exr
from ltcli.io.images import srgb_to_linear
from ltcli.relight.views import view_hits
from ltcli.sdf.analytic import Sphere
from ltcli.workspace import Workspace
from stages import evaluate, ingest
from test_relight_views import _camera

RES = 32
GT_RGB = float(srgb_to_linear(np.array(0.5)))
GT_ALBEDO = np.array([0.6, 0.4, 0.2])
GT_CITY = 0.3
RAMP = np.linspace(0.8, 1.2, RES)[None, :, None] * np.ones((RES, 1, 3))    # an error no scale removes


def _scene(root):
    """2 train + 2 test views of a sphere: constant colour, albedo and 'city' relit image."""
    sph = Sphere(radius=0.5)
    eyes = [[2.5, 0, 0.5], [0, 2.5, 0.5], [-2.5, 0.3, 0.8], [0.4, -2.5, 0.2]]
    for i, eye in enumerate(eyes):
        d = root / (f"train_{i:03d}" if i < 2 else f"test_{i - 2:03d}")
        d.mkdir(parents=True)
        cam = _camera(eye, res=RES)
        a = view_hits(sph, cam).mask.astype(np.float32)[..., None]
        gl = cam.c2w @ np.diag([1.0, -1.0, -1.0, 1.0])
        (d / "metadata.json").write_text(json.dumps({"cam_transform_mat": gl.ravel().tolist(), "imw": RES, "imh": RES,
                                                     "cam_angle_x": math.radians(40.0)}))
        exr.write_rgb_exr(d / "rgba.exr", np.concatenate([np.full((RES, RES, 3), GT_RGB) * a, a], -1), preview=False)
        exr.write_rgb_exr(d / "albedo.exr", np.broadcast_to(GT_ALBEDO, (RES, RES, 3)) * a, preview=False)
        exr.write_rgb_exr(d / "rgba_city.exr", np.concatenate([np.full((RES, RES, 3), GT_CITY) * a, a], -1),
                          preview=False)


def _surface_artifact(ws, dataset, srgb):
    """A surface artifact written by hand: NeuS test renders of one constant sRGB value."""
    params = {"preset": "fast", "iters": 1, "batch_rays": 1, "seed": 0, "val_every": None, "test_views": 2,
              "device": "cpu", "overrides": {}}
    with ws.open_run("surface", params, inputs={"dataset": dataset}) as run:
        (run.dir / "test").mkdir()
        for v in ("test_000", "test_001"):
            exr.write_rgb_exr(run.dir / "test" / f"{v}.exr", np.full((RES, RES, 3), srgb_to_linear(np.array(srgb)),
                                                                      np.float32))
        run.metrics.update({"test_psnr": None, "test_ssim": None, "iters": 1, "wall_s": 0.0})
    return run.artifact


def _relight_artifact(ws, dataset, iters, novel_srgb, albedo_div, city_k, surface=None):
    """A relight artifact written by hand: constant images with known errors."""
    views = ["test_000", "test_001"]
    params = {"probes": ["/probes/city.exr"], "rotate": 0.0, "exposure": "none", "views": "test", "olat": [],
              "olat_intensity": 200.0, "res": None, "lights": None, "method": "ltrace", "iters": iters,
              "filter": "sphere", "visibility_vs_gt": True}
    inputs = {"dataset": dataset} | ({"surface": surface} if surface is not None else {})
    with ws.open_run("relight", params, inputs=inputs) as run:
        for v in views:
            for rel, val in ((f"novel/{v}", np.full(3, srgb_to_linear(np.array(novel_srgb)))),
                             (f"albedo/{v}", GT_ALBEDO / albedo_div), (f"relit/city/{v}", GT_CITY * city_k * RAMP)):
                (run.dir / rel).parent.mkdir(parents=True, exist_ok=True)
                exr.write_rgb_exr(run.dir / f"{rel}.exr", np.broadcast_to(val, (RES, RES, 3)).astype(np.float32).copy())
        run.metrics.update({"views": views, "light_grid": "16x32", "hit_pixels": 1, "visibility_sdf": "ltrace:neural",
                            "visibility_vs_reference": {"agreement": 0.9 + 0.01 * iters / 20, "false_shadow": 0.06,
                                                        "false_light": 0.04 - 0.01 * iters / 20, "pairs": 1000},
                            "learned_light_mean_luma": 1.0,
                            "probes": [{"name": "city", "path": "/probes/city.exr", "source_size": [512, 1024],
                                        "negatives_clamped": 0, "min_value": 0.0, "exposure_scale": 1.0}]})
    return run.artifact


def test_evaluate_stage_tables_match_closed_forms(tmp_path):
    _scene(tmp_path / "scene")
    ws = Workspace(tmp_path / "ws")
    dataset = ingest.run(ws, {"path": str(tmp_path / "scene")})
    surface = _surface_artifact(ws, dataset, 0.45)
    _relight_artifact(ws, dataset, 20, novel_srgb=0.55, albedo_div=np.array([2.0, 1.0, 0.5]), city_k=1.0,
                      surface=surface)
    _relight_artifact(ws, dataset, 80, novel_srgb=0.6, albedo_div=np.array([1.0, 1.0, 1.0]), city_k=0.5,
                      surface=surface)
    art = evaluate.run(ws, {"lpips": "none", "json": str(tmp_path / "records.json")})
    recs = tables.read_json(art.file("records.json"))
    assert tables.read_json(tmp_path / "records.json") == recs
    get = {(r.method, r.table, r.metric): r for r in recs}
    # sRGB offset 0.05 / 0.1 on every foreground pixel: 20 log10(1/0.05) and 20 dB
    assert get[("Ours", "novel_view", "psnr")].value == pytest.approx(26.0206, abs=2e-3)
    assert get[("Ours (v002)", "novel_view", "psnr")].value == pytest.approx(20.0, abs=2e-3)
    assert get[("NeuS", "novel_view", "psnr")].value == pytest.approx(26.0206, abs=2e-3)   # -0.05 in sRGB
    assert ("NeuS", "time", "surface") in get and ("NeuS", "relight_raw", "psnr") not in get
    assert get[("Ours", "albedo_aligned", "psnr")].note == "scale=(2, 1, 0.5)"
    assert get[("Ours", "albedo_aligned", "psnr")].value > 60.0
    assert get[("Ours", "albedo_raw", "psnr")].value < 20.0
    # the second relight is the first at half brightness: worse raw, identical once aligned
    raw1, raw2 = (get[(m, "relight_raw:city", "psnr")].value for m in ("Ours", "Ours (v002)"))
    al1, al2 = (get[(m, "relight_aligned:city", "psnr")].value for m in ("Ours", "Ours (v002)"))
    assert raw2 < raw1 - 3.0 and al2 == pytest.approx(al1, abs=1e-6)
    assert get[("Ours", "relight_aligned", "psnr")].value == pytest.approx(al1)      # one probe: all = city
    assert get[("Ours", "novel_view", "lpips")].value is None
    assert get[("Ours (v002)", "visibility", "agreement")].value == pytest.approx(0.94)
    assert get[("Ours", "visibility", "false_light")].n == 1000
    assert get[("Ours", "time", "relight")].value >= 0 and ("Ours", "time", "dataset") in get
    md = art.file("tables.md").read_text()
    assert "| Method | ws | Avg |" in md and "| Ours (v002) | 20.000 | 20.000 |" in md
    assert tables.read_csv(art.file("tables.csv")) == recs
    assert art.metrics["lpips"] == "n/a: not requested" and art.metrics["methods"]["Ours"] == "relight/v001"
    assert "plots/psnr_vs_time.png" in art.metrics["plots"] and art.file("plots/pareto_relight.png")
    assert evaluate.run(ws, {"lpips": "none"}).path == art.path                 # cache hit


def test_evaluate_without_results_is_a_one_line_error(tmp_path):
    _scene(tmp_path / "scene")
    ws = Workspace(tmp_path / "ws")
    ingest.run(ws, {"path": str(tmp_path / "scene")})
    with pytest.raises(LtraceError, match="nothing to evaluate") as err:
        evaluate.run(ws, {"lpips": "none"})
    assert "\n" not in str(err.value) and not (ws.root / "eval").exists()
    with pytest.raises(LtraceError, match="--lpips must be"):
        evaluate.run(ws, {"lpips": "squeeze"})


def test_evaluate_cli_prints_tables_and_writes_json(tmp_path):
    import os
    import subprocess
    import sys

    _scene(tmp_path / "scene")
    ws = Workspace(tmp_path / "ws")
    dataset = ingest.run(ws, {"path": str(tmp_path / "scene")})
    _relight_artifact(ws, dataset, 20, novel_srgb=0.55, albedo_div=np.ones(3), city_k=1.0)
    env = dict(os.environ, LTRACE_RUNS=str(tmp_path / "runs"))
    cmd = [sys.executable, "-m", "ltcli.cli", "evaluate", str(ws.root), "--lpips", "none"]
    r = subprocess.run(cmd + ["--json", str(tmp_path / "r.json")], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "## Novel view synthesis" in r.stdout and "| Ours | 26.021 | 26.021 |" in r.stdout
    assert len(tables.read_json(tmp_path / "r.json")) > 10
    with pytest.raises(LtraceError, match="--json .* does not exist"):
        evaluate.run(ws, {"lpips": "none", "json": str(tmp_path / "no" / "r.json")})


def test_evaluate_surface_alone_scores_the_neus_novel_views(tmp_path):
    # a dataset fitted for novel views only (lego in make eval): no relight, no mesh
    _scene(tmp_path / "scene")
    ws = Workspace(tmp_path / "ws")
    dataset = ingest.run(ws, {"path": str(tmp_path / "scene")})
    surface = _surface_artifact(ws, dataset, 0.4)
    art = evaluate.run(ws, {"lpips": "none"})
    get = {(r.method, r.table, r.metric): r.value for r in tables.read_json(art.file("records.json"))}
    assert get[("NeuS", "novel_view", "psnr")] == pytest.approx(20.0, abs=2e-3)      # -0.1 in sRGB
    assert art.inputs["surface"]["ref"] == surface.ref and art.metrics["methods"] == {}
