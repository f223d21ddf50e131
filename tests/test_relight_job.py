"""A whole relight payload on an analytic scene: files, values against closed forms, sheet."""

import numpy as np
import pytest

from ltcli.io import exr
from ltcli.io.images import read_image
from ltcli.lights import LightGrid
from ltcli.relight.exposure import exposure_scales
from ltcli.relight.job import RelightJob, run_job
from ltcli.relight.probe import prepare_probe
from ltcli.relight.views import constant_material, ltrace_visibility, sdf_hits
from ltcli.sdf.analytic import Sphere
from ltcli.tracing.params import LTraceParams
from test_relight_views import _camera


@pytest.mark.parametrize("lights", [None, (8, 16)])
def test_relight_job_writes_every_view_probe_and_olat_with_closed_form_values(tmp_path, lights):
    rho = np.array([0.5, 0.4, 0.3])
    train = LightGrid(4, 8)
    grid = train if lights is None else LightGrid(*lights)
    probe_path = tmp_path / "flat.exr"
    L = np.array([2.0, 1.0, 4.0], np.float32)
    exr.write_rgb_exr(probe_path, np.broadcast_to(L, (8, 16, 3)).copy(), preview=False)
    probe = prepare_probe(probe_path, grid)
    learned = np.full((train.n, 3), 0.5, np.float32)
    scales = exposure_scales("match-mean", [probe.light], grid, learned if lights is None else
                             np.full((grid.n, 3), 0.5, np.float32))
    sdf = Sphere(radius=0.5)
    job = RelightJob(views=[("a", _camera([2.5, 0, 0.3], res=48)), ("b", _camera([0, -2.5, 0.8], res=48))],
                     hits=sdf_hits(sdf), visibility=ltrace_visibility(sdf.to_grid(64), LTraceParams()),
                     material=constant_material(rho), learned=learned, train_grid=train, grid=grid,
                     probes=[probe], scales=scales, olat=[grid.w + 2], olat_intensity=100.0, res=24,
                     background=np.ones(3, np.float32))
    metrics = run_job(job, tmp_path / "out")
    out = tmp_path / "out"
    for rel in ("novel/a", "albedo/b", "visibility/a", "relit/flat/a", "relit/flat/b", f"olat/{grid.w + 2:04d}/b",
                "lights/flat"):
        assert (out / f"{rel}.exr").is_file() and (out / f"{rel}.png").is_file(), rel
    assert metrics["downscale"] == 2 and metrics["views"] == ["a", "b"]
    assert metrics["probes"][0]["exposure_scale"] == pytest.approx(0.5 * 0.9999 / (L @ [0.2989, 0.587, 0.114]))
    relit = exr.read_rgb_exr(out / "relit/flat/a.exr")
    novel = exr.read_rgb_exr(out / "novel/a.exr")
    assert relit.shape == (24, 24, 3)
    mask = np.any(relit != 1.0, axis=-1)
    assert 0.15 < mask.mean() < 0.6
    # convex sphere, constant light: every hit is rho * L * s (coarse grids: 4x8 quadrature ~7 %, 8x16 ~2 %)
    tol = 0.08 if lights is None else 0.03
    np.testing.assert_allclose(np.median(relit[mask] / (rho * L * scales[0]), axis=0), 1.0, atol=tol)
    # match-mean gives the probe the learned light's power: relit == novel up to quadrature
    np.testing.assert_allclose(np.median(novel[mask] / (rho * 0.5), axis=0), 1.0, atol=tol)
    sheet = read_image(out / "contact_sheet.png")
    assert sheet.shape[0] > 2 * 24 and sheet.shape[1] > 2 * 24          # 2 views x (learned + 1 probe) + header
    olat = exr.read_rgb_exr(out / f"olat/{grid.w + 2:04d}/b.exr")
    assert olat.max() > 0 and (olat[mask] == 0).any()                  # lit side and dark side


def test_finer_light_grids_converge_to_the_reference():
    # a sun-like hot spot plus sky: coarse grids blur the sun's shadow; error must fall with the grid
    from ltcli.relight.bench import light_grid_study

    probe = np.full((32, 64, 3), 0.2, np.float32)
    probe[6:8, 20:22] = 400.0
    rows = light_grid_study(probe, [(4, 8), (8, 16)], reference=(16, 32), res=24)
    assert [r["grid"] for r in rows] == ["4x8", "8x16", "16x32"]
    assert rows[0]["rel_err"] > rows[1]["rel_err"] > 0.0 == rows[2]["rel_err"]
    assert rows[1]["psnr"] > rows[0]["psnr"] and rows[2]["psnr"] == float("inf")
