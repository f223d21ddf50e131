"""The relight stage end to end on a tiny scene: ingest -> visibility (GT mesh) -> factorize
(Lambert, a few steps) -> relight -> evaluate."""

import json

import numpy as np
import pytest
import trimesh

from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.workspace import Workspace
from stages import evaluate, factorize, ingest, relight, visibility
from test_evaluate_stage import _scene


@pytest.fixture(scope="module")
def factored(tmp_path_factory):
    root = tmp_path_factory.mktemp("relight_stage")
    _scene(root / "scene")
    (root / "scene" / "gt").mkdir()
    trimesh.creation.icosphere(subdivisions=3, radius=0.5).export(root / "scene" / "gt" / "mesh.ply")
    probe = root / "flat.exr"
    exr.write_rgb_exr(probe, np.full((8, 16, 3), 0.8, np.float32), preview=False)
    ws = Workspace(root / "ws")
    ingest.run(ws, {"path": str(root / "scene")})
    visibility.run(ws, {"lights": "4x8", "grid_res": 48})
    factorize.run(ws, {"brdf": "lambert", "iters": 20, "rays": 256})
    return ws, probe


def test_relight_stage_writes_views_reuses_visibility_and_caches(factored):
    ws, probe = factored
    art = relight.run(ws, {"probes": [str(probe)], "olat": "1:2"})
    m = art.metrics
    assert m["views"] == ["test_000", "test_001"] and m["views_from_visibility"] == 2
    assert m["light_grid"] == "4x8" and m["visibility_sdf"].startswith("ltrace@20:gt-mesh")
    assert art.params["olat"] == [10] and m["probes"][0]["exposure_scale"] == 1.0
    for rel in ("novel/test_000.exr", "albedo/test_001.png", "relit/flat/test_000.exr", "olat/0010/test_001.exr",
                "lights/flat.exr", "contact_sheet.png"):
        assert art.file(rel).is_file()
    # a convex sphere: L-Tracing on the baked GT grid agrees with exact rays on the GT mesh
    assert m["visibility_vs_reference"]["agreement"] > 0.97
    relit = exr.read_rgb_exr(art.file("relit/flat/test_000.exr"))
    albedo = exr.read_rgb_exr(art.file("albedo/test_000.exr"))
    fg = np.any(relit != 1.0, axis=-1)
    # flat probe, V = 1 on a convex object: relit = albedo * 0.8 up to the 4x8 quadrature (~7 %)
    np.testing.assert_allclose(np.median(relit[fg] / (albedo[fg] * 0.8), axis=0), 1.0, atol=0.1)
    assert relight.run(ws, {"probes": [str(probe)], "olat": "1:2"}).path == art.path      # cache hit
    ev = evaluate.run(ws, {"lpips": "none"})
    assert "Ours, LT" in ev.metrics["methods"] and "relight_raw:flat" not in ev.metrics["tables"]  # no GT for 'flat'


def test_relight_stage_finer_light_grid_traces_again(factored):
    ws, probe = factored
    art = relight.run(ws, {"probes": [str(probe)], "lights": "8x16", "res": 16, "visibility_vs_gt": False})
    assert art.metrics["views_from_visibility"] == 0 and art.metrics["downscale"] == 2
    assert exr.read_rgb_exr(art.file("relit/flat/test_001.exr")).shape == (16, 16, 3)
    assert "visibility_vs_reference" not in art.metrics


def test_relight_stage_bad_input_writes_nothing(factored, tmp_path):
    ws, probe = factored
    before = sorted(p.name for p in (ws.root / "relight").iterdir())
    bad = tmp_path / "square.exr"
    exr.write_rgb_exr(bad, np.ones((8, 8, 3), np.float32), preview=False)
    for params, words in (({"probes": [str(bad)]}, "2:1"), ({"probes": [str(probe)], "olat": "99"}, "--olat"),
                          ({"probes": [str(tmp_path / "nowhere.exr")]}, "does not exist"),
                          ({"probes": [str(probe)], "exposure": "auto"}, "--exposure")):
        with pytest.raises(LtraceError, match=words):
            relight.run(ws, params)
    assert sorted(p.name for p in (ws.root / "relight").iterdir()) == before
    assert json.loads((ws.root / "relight" / before[0] / "manifest.json").read_text())["stage"] == "relight"
