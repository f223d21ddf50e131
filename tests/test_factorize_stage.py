"""``stages/factorize.py`` end to end on a tiny NeRFactor-layout sphere scene with a hand-made
visibility artifact (exact hits; V = 1, the sphere being convex), rendered through the
shading integral with a known constant albedo and a known 8x16 light."""

import json
import math

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.factorize.checkpoint import load_factors
from ltcli.factorize.train import PRESETS
from ltcli.io import exr
from ltcli.lights import LightGrid
from ltcli.reflectance.shading import contributing_pairs, grid_tensors, shade
from ltcli.relight.views import view_hits
from ltcli.sdf.analytic import Sphere
from ltcli.workspace import Workspace
from stages import factorize, ingest
from test_relight_views import _camera
from single_thread import one_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

RES = 24
EDGE: dict = {}
GRID = LightGrid(8, 16)
ALBEDO = np.array([0.6, 0.4, 0.2])
EYES = {"train_000": [2.5, 0, 0.5], "train_001": [0, 2.5, 0.5], "train_002": [-2.5, 0.3, 0.8],
        "val_000": [0.4, -2.5, 0.2]}
VIS_PARAMS = {"method": "mesh", "sdf": "gt-mesh", "views": "all", "shard": "0/1", "lights": "8x16", "downscale": 1,
              "grid_res": 128, "device": "cpu", "iters": 20, "rule": "converge", "eps": 1e-3, "offset": 1e-2,
              "start": None, "relax": 1.0, "adaptive": None, "lipschitz": 1.0, "radius": 1.0, "delta": 0.1}


def _light() -> torch.Tensor:
    d, _ = grid_tensors(GRID, dtype=torch.float64)
    return (0.5 + 2.0 * d[:, 2].clamp_min(0) + 1.5 * d[:, 0].clamp_min(0))[:, None].expand(-1, 3).contiguous()


def _scene(root):
    sph = Sphere(radius=0.5)
    geo = {}
    for name, eye in EYES.items():
        cam = _camera(eye, res=RES)
        hits = view_hits(sph, cam)
        n = torch.as_tensor(hits.normals, dtype=torch.float64)
        pairs = contributing_pairs(n, None, GRID)
        rgb = shade(_light(), pairs, torch.as_tensor(ALBEDO / math.pi).expand(pairs.point.shape[0], 3)).numpy()
        img = np.ones((RES * RES, 4))
        img[:, 3] = 0.0
        img[hits.pixel, :3] = rgb
        img[hits.pixel, 3] = 1.0
        if name == "train_000":     # one edge-like pixel: 75 % coverage (ingest composites it on white)
            k = hits.pixel[0]
            img[k, 3] = 0.75
            EDGE.update(pixel=int(k), radiance=rgb[0].copy())
        a = img[:, 3].reshape(RES, RES, 1)
        d = root / name
        d.mkdir(parents=True)
        gl = cam.c2w @ np.diag([1.0, -1.0, -1.0, 1.0])
        (d / "metadata.json").write_text(json.dumps({"cam_transform_mat": gl.ravel().tolist(), "imw": RES,
                                                     "imh": RES, "cam_angle_x": math.radians(40.0)}))
        exr.write_rgb_exr(d / "rgba.exr", img.reshape(RES, RES, 4), preview=False)
        exr.write_rgb_exr(d / "albedo.exr", np.broadcast_to(ALBEDO, (RES, RES, 3)) * a, preview=False)
        geo[name] = hits
    return geo


def _visibility(ws, dataset, geo):
    with ws.open_run("visibility", VIS_PARAMS, inputs={"dataset": dataset}) as run:
        for name, hits in geo.items():
            d = run.dir / "views" / name
            d.mkdir(parents=True)
            ch = {c: np.zeros(RES * RES, np.float32) for c in ("P.x", "P.y", "P.z", "N.x", "N.y", "N.z", "hit")}
            for k, c in enumerate(("P.x", "P.y", "P.z")):
                ch[c][hits.pixel] = hits.points[:, k]
            for k, c in enumerate(("N.x", "N.y", "N.z")):
                ch[c][hits.pixel] = hits.normals[:, k]
            ch["hit"][hits.pixel] = 1.0
            exr.write_exr(d / "geometry.exr", {c: v.reshape(RES, RES) for c, v in ch.items()}, half=False)
            exr.write_exr(d / "vis.exr", {c: np.ones((RES, RES), np.float32) for c in exr.texel_channel_names(GRID.n)},
                          attrs={"ltrace.light_h": GRID.h, "ltrace.light_w": GRID.w})
        run.metrics.update({"views": len(geo), "rays": 0, "rays_per_s": 0.0, "trace_seconds": 0.0,
                            "hit_pixels": sum(len(h.pixel) for h in geo.values()), "method": "mesh",
                            "mean_visibility": 1.0, "light_h": GRID.h, "light_w": GRID.w})
    return run.artifact


@pytest.fixture(scope="module")
def factors(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    geo = _scene(root / "src")
    ws = Workspace(root / "ws")
    dataset = ingest.run(ws, {"path": str(root / "src")})
    _visibility(ws, dataset, geo)
    return ws, factorize.run(ws, {"brdf": "lambert", "iters": 60, "rays": 256})


def test_stage_writes_the_factors_payload(factors):
    ws, art = factors
    for rel in ("checkpoint.pt", "light.exr", "light.png", "training_curve.png"):
        assert (art.path / rel).is_file(), rel
    for name in EYES:
        for kind in ("albedo", "rgb"):
            assert (art.path / "views" / name / f"{kind}.exr").is_file()
            assert (art.path / "views" / name / f"{kind}.png").is_file()
    light = exr.read_rgb_exr(art.path / "light.exr")
    assert light.shape == (GRID.h, GRID.w, 3) and (light >= 0).all()
    m = art.metrics
    assert m["brdf_model"] == "lambert" and m["light_grid"] == "8x16" and m["samples_val"] > 0
    # plumbing check (the numerics are tests/test_factorize.py): on a convex sphere with V = 1,
    # albedo x irradiance is ambiguous beyond the per-channel scale, so only a loose bound;
    # the val view must re-render
    assert m["albedo_psnr_aligned"] >= 18.0 and m["rerender_psnr"] >= 25.0
    assert np.isfinite(m["albedo_psnr_raw"]) and m["wall_s"] > 0


def test_checkpoint_reloads_the_same_factors(factors):
    _, art = factors
    model = load_factors(art.path)
    assert model.kind == "lambert" and (model.grid.h, model.grid.w) == (GRID.h, GRID.w)
    geo, _ = exr.read_exr(art.path.parent.parent / "visibility" / "v001" / "views" / "val_000" / "geometry.exr")
    hit = geo["hit"].reshape(-1) > 0.5
    pts = np.stack([geo[c].reshape(-1)[hit] for c in ("P.x", "P.y", "P.z")], -1)
    albedo = model.albedo(torch.as_tensor(pts)).detach().numpy()
    written = exr.read_rgb_exr(art.path / "views" / "val_000" / "albedo.exr").reshape(-1, 3)[hit]
    np.testing.assert_allclose(albedo, written, atol=1e-5)
    # same parameters -> a cache hit, no new version
    ws, _ = factors
    again = factorize.run(ws, {"brdf": "lambert", "iters": 60, "rays": 256})
    assert again.ref == art.ref
    # force travels inside params (as for every stage) and is not a stored parameter
    forced = factorize.run(ws, {"brdf": "lambert", "iters": 60, "rays": 256, "force": True})
    assert forced.ref != art.ref and "force" not in forced.params


def test_bad_input_is_a_one_line_error(factors, tmp_path):
    ws, _ = factors
    with pytest.raises(LtraceError, match="--brdf"):
        factorize.run(ws, {"brdf": "phong"})
    with pytest.raises(LtraceError, match="unknown parameters"):
        factorize.run(ws, {"roughness": 0.3})
    empty = Workspace(tmp_path / "ws")
    empty.ensure()
    with pytest.raises(LtraceError):
        factorize.run(empty, {})


def test_partial_coverage_pixels_are_uncomposited(factors):
    from ltcli.dataset import Dataset
    from ltcli.factorize.inputs import load_view

    ws, _ = factors
    ds = Dataset(ws.resolve_input("dataset"))
    samples, _ = load_view(ds, ws.resolve_input("visibility").path, "train_000", GRID, 0)
    row = (samples.pixel == EDGE["pixel"]).nonzero()[0, 0]
    np.testing.assert_allclose(samples.rgb[row].numpy(), EDGE["radiance"], rtol=2e-3)


def test_a_changed_preset_is_not_a_cache_hit(factors, monkeypatch):
    """The resolved config is a cache source: the same params under a changed preset definition
    make a new version."""
    ws, art = factors
    monkeypatch.setitem(PRESETS, "fast", {**PRESETS["fast"], "lr": 1e-3})
    changed = factorize.run(ws, {"brdf": "lambert", "iters": 60, "rays": 256})
    assert changed.ref != art.ref and changed.params == art.params
