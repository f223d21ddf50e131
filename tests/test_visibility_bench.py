"""The visibility benchmark library on a tiny configuration: scores against hand-made truths,
the marching-cubes mesh of a grid, every record key, the written files."""

import json

import numpy as np
import pytest
import trimesh

from ltcli.errors import LtraceError
from ltcli.sdf.analytic import Sphere
from ltcli.tracing import bench


def test_score_counts_errors_over_traced_pairs_only():
    truth = np.array([[1, 1, 0, 0], [1, 0, 0, 1]], np.uint8)
    traced = np.array([[1, 1, 1, 0], [1, 1, 1, 1]], bool)
    vis = np.array([[1, 0, 1, 1], [1, 0, 0, 0.7]], np.float32)
    s = bench.score(vis, truth, traced)
    assert s["agreement"] == pytest.approx(5 / 7)
    assert s["false_visible"] == pytest.approx(1 / 7) and s["false_occluded"] == pytest.approx(1 / 7)
    assert s["mean_vis_abs_err"] == pytest.approx((abs(3 / 4 - 2 / 4) + abs(1.7 / 4 - 2 / 4)) / 2)


def test_marching_cubes_mesh_of_a_grid_sphere_has_its_radius():
    mesh = bench.marching_cubes_mesh(Sphere((0.1, 0, 0), 0.5).to_grid(48, 1.0))
    r = np.linalg.norm(mesh.vertices - [0.1, 0, 0], axis=1)
    assert abs(r.mean() - 0.5) < 5e-3 and mesh.is_watertight


def test_bench_scene_rows_and_outputs(tmp_path):
    a = trimesh.creation.box(extents=(0.8, 0.8, 0.1))
    b = trimesh.creation.icosphere(3, radius=0.2).apply_translation((0, 0, 0.35))
    mesh = trimesh.util.concatenate([a, b])
    cfg = bench.BenchConfig(views=2, res=24, max_points=150, volume_points=5, torch_points=5, grid_resolutions=(48,),
                            view512=False)
    rows, ab = bench.bench_scene("tiny", mesh, cfg, lambda s: None)
    methods = {r["method"] for r in rows}
    assert methods == {"mesh-gt", "mesh-extracted", "ltrace", "ltrace-torch", "volume"}
    for r in rows:
        assert set(bench.KEYS) <= set(r) and 0 <= r["agreement"] <= 1 and r["rays"] > 0
    gt = next(r for r in rows if r["method"] == "mesh-gt")
    assert gt["agreement"] == 1.0
    conv = {r["iters"]: r for r in rows if r["method"] == "ltrace" and r["rule"] == "converge"}
    assert conv[80]["agreement"] > 0.9
    files = bench.write_outputs(rows, {"tiny": ab}, tmp_path)
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)
    assert len(json.loads((tmp_path / "results.json").read_text())) == len(rows)
    with pytest.raises(LtraceError):
        bench.load_scene("no-such-scene", None)
