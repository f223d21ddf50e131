"""bench geometry plumbing: scene sources and the table (the fits themselves run in `ltrace bench geometry`)."""

import pytest
from rich.console import Console

from ltcli.errors import LtraceError
from ltcli.geometry_bench import GeometryBenchConfig, results_table, scene_source


def test_scene_sources(tmp_path):
    assert scene_source("thin", tmp_path) == ("builtin:thin", {})
    with pytest.raises(LtraceError, match="no DTU scan24 folder"):
        scene_source("dtu", tmp_path)
    (tmp_path / "multiview" / "dtu_scan24_neus").mkdir(parents=True)
    assert scene_source("dtu", tmp_path)[0] == str(tmp_path / "multiview" / "dtu_scan24_neus")
    with pytest.raises(LtraceError, match="unknown scene 'lego'"):
        scene_source("lego", tmp_path)


def test_table_rows_with_and_without_ground_truth():
    base = {"views_train": 100, "size": "128x128", "iters": 400, "fit_wall_s": 300.0, "fit_cpu_s": 250.0,
            "mesh_wall_s": 20.0, "mesh_cpu_s": 15.0, "test_psnr": 21.5, "load_avg_start": 3.0}
    rows = [{**base, "scene": "blocks", "chamfer_l1_pct": 0.812, "chamfer_l1_pct_se": 0.004,
             "normal_consistency": 0.9312, "fscore": 0.71, "observed_chamfer_l1_pct": 0.377,
             "observed_normal_consistency": 0.9123, "observed_fscore": 0.83, "observed_fraction_gt": 0.68},
            {**base, "scene": "dtu", "chamfer_l1_pct": None, "chamfer_l1_pct_se": None,
             "normal_consistency": None, "fscore": None}]
    console = Console(width=260, record=True)
    console.print(results_table(rows, GeometryBenchConfig()))
    text = console.export_text()
    assert "0.812±0.004" in text and "0.9312" in text and "0.377" in text and "0.9123" in text and "0.68" in text
    assert [line for line in text.splitlines() if "dtu" in line][0].count("n/a") == 7


def test_dtu_mesh_is_the_largest_piece_of_what_two_views_see_and_sets_win(tmp_path):
    """The stage params bench_scene passes (fake stages record them): DTU gets min_views 2 and
    the largest component and is ingested with every image in train (holdout 0), the built-ins
    neither, and ``--set extract-mesh.KEY`` overrides both."""
    from types import SimpleNamespace
    from ltcli.geometry_bench import bench_scene
    (tmp_path / "multiview" / "dtu_scan24_neus").mkdir(parents=True)
    calls = []

    def stage(metrics):
        def run(ws, params):
            calls.append(params)
            return SimpleNamespace(metrics=metrics, params={"resolution": 256, **params}, manifest={"timings": {}},
                                   path=tmp_path, ref="x/v001")
        return run

    ingest = stage({"views_train": 9, "width": 200, "height": 150})
    fit = stage({"iters": 10, "test_psnr": 20.0, "test_ssim": 0.5})
    extract = stage({"faces": 100})
    for scene, mesh_params, expected in [("dtu", {}, (2, True)), ("thin", {}, (None, False)),
                                         ("dtu", {"min_views": 3, "largest_component": False}, (3, False))]:
        calls.clear()
        cfg = GeometryBenchConfig(mesh_params=mesh_params)
        rec = bench_scene(scene, None, tmp_path, cfg, ingest, fit, extract)
        assert (calls[-1].get("min_views"), calls[-1]["largest_component"]) == expected
        assert rec["largest_component"] == expected[1]
        assert calls[0].get("holdout") == (0 if scene == "dtu" else None)


def test_cavity_regions_hold_blocks_holes_and_well_in_the_normalized_frame():
    """Blocks' GT mesh normalized (scale 1.2 about (0, 0, -0.04)): the mapped regions hold the
    cavities' closed-form areas (five 2 x 2 x 2 voxel holes: floor plus walls 20 V^2 each; the
    2 x 2 x 9 voxel well: 76 V^2), and the mesh against itself leaves no Chamfer or deficit."""
    import numpy as np

    from ltcli.geometry_bench import cavity_regions
    from ltcli.metrics.mesh import region_shares
    from ltcli.synth import scenes

    scale, centre = 1.2, np.array([0.0, 0.0, -0.04])
    mesh = scenes.gt_mesh(scenes.builtin("blocks"))
    mesh.apply_translation(-centre)
    mesh.apply_scale(scale)
    regions = cavity_regions(scenes.cavity_boxes("blocks"), {"scale": scale, "center": centre.tolist()})
    shares = region_shares(mesh, mesh, regions, n_samples=50_000, index_samples=20_000)
    v2 = (scenes.VOXEL * scale) ** 2
    for kind, area in (("holes", 5 * 20 * v2), ("well", 76 * v2)):
        part = shares[kind]
        assert part["gt_share"] == pytest.approx(area / mesh.area, rel=0.05)
        assert part["pred_share"] == pytest.approx(area / mesh.area, rel=0.05)     # its own samples
        assert part["chamfer_l1_pct"] == pytest.approx(0, abs=1e-9) and part["nc_deficit"] == pytest.approx(0, abs=1e-9)
