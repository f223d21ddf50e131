"""Relighting library: closed-form renders, probe rotation, bad probes, exposure rules."""

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.lights import LightGrid, texel_directions
from ltcli.paths import data_root
from ltcli.relight import exposure
from ltcli.relight.probe import olat_light, parse_texels, prepare_light, prepare_probe, resolve_probe
from ltcli.relight.render import relight_points

PROBES = data_root() / "probes"


def _sphere_normals(n: int = 4000) -> np.ndarray:
    """Fibonacci-sphere unit normals (n, 3): a Lambertian sphere seen from everywhere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _render(normals: np.ndarray, albedo: np.ndarray, light: np.ndarray, grid: LightGrid,
            vis: torch.Tensor | None = None) -> np.ndarray:
    n = torch.as_tensor(normals, dtype=torch.float64)
    a = torch.as_tensor(np.broadcast_to(albedo, normals.shape).copy(), dtype=torch.float64)
    (out,) = relight_points(n, n.clone(), a, [torch.as_tensor(light, dtype=torch.float64)], grid, vis=vis,
                            chunk=1000)
    return out.numpy()


@pytest.mark.parametrize("h, tol", [(16, 6e-3), (32, 1.2e-3)])
def test_lambertian_sphere_under_constant_probe_renders_albedo_times_radiance(tmp_path, h, tol):
    # Closed form: a Lambertian BRDF rho/pi under constant radiance L with V = 1 reflects
    # rho/pi * L * integral of cos over the hemisphere = rho * L, for every normal. The light grid
    # is a quadrature of that integral (error O(1/h^2)), so the tolerance shrinks with h.
    rho = np.array([0.8, 0.5, 0.2])
    L = np.array([2.0, 3.0, 0.5], np.float32)
    path = tmp_path / "constant.exr"
    exr.write_rgb_exr(path, np.broadcast_to(L, (64, 128, 3)).copy(), preview=False)
    grid = LightGrid(h, 2 * h)
    probe = prepare_probe(path, grid)
    np.testing.assert_allclose(probe.light, np.broadcast_to(L, (grid.n, 3)), rtol=1e-6)
    normals = _sphere_normals(3000)
    out = _render(normals, rho, probe.light, grid, vis=torch.ones(3000, grid.n))
    np.testing.assert_allclose(out / (rho * L), 1.0, atol=tol)


def test_visibility_zero_gives_black_and_half_visibility_halves():
    grid = LightGrid(8, 16)
    normals = _sphere_normals(200)
    light = np.ones((grid.n, 3))
    full = _render(normals, np.array([0.5, 0.5, 0.5]), light, grid)
    none = _render(normals, np.array([0.5, 0.5, 0.5]), light, grid, vis=torch.zeros(200, grid.n))
    half = _render(normals, np.array([0.5, 0.5, 0.5]), light, grid, vis=torch.full((200, grid.n), 0.5))
    assert np.all(none == 0.0)
    np.testing.assert_allclose(half, 0.5 * full, rtol=1e-12)


def _brightest_azimuth(light: np.ndarray, grid: LightGrid) -> float:
    normals = _sphere_normals(6000)
    out = _render(normals, np.array([0.7, 0.7, 0.7]), light, grid)
    n = normals[np.argmax(out[:, 0])]
    return float(np.degrees(np.arctan2(n[1], n[0])))


def test_rotating_probe_by_90_degrees_moves_hot_texel_highlight_a_quarter_turn():
    src = np.zeros((32, 64, 3), np.float32)
    src[14:16, 30:32] = 50.0                        # one 16x32 texel: row 7, col 15 (near +X)
    grid = LightGrid(16, 32)
    light0, _ = prepare_light(src, grid)
    light90, _ = prepare_light(src, grid, rotate_deg=90.0)
    assert np.count_nonzero(light0[:, 0]) == 1 and np.count_nonzero(light90[:, 0]) == 1
    d0 = texel_directions(16, 32)[7, 15]
    az_expect = np.degrees(np.arctan2(d0[1], d0[0]))
    az0 = _brightest_azimuth(light0, grid)
    az90 = _brightest_azimuth(light90, grid)
    assert az0 == pytest.approx(az_expect, abs=3.0)
    # +90 deg about +Z (right-handed): the highlight turns from near +X to near +Y
    assert (az90 - az0) % 360.0 == pytest.approx(90.0, abs=3.0)
    assert az90 == pytest.approx(az_expect + 90.0, abs=3.0)


def _write_float_exr(path: Path, img: np.ndarray) -> None:
    """Raw OIIO float EXR writer (ltrace's own writer refuses NaN, which this test needs)."""
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], "float"))
    out.write_image(np.ascontiguousarray(img, np.float32))
    out.close()


@pytest.mark.parametrize("kind, words", [
    ("square", "2:1"), ("nan", "NaN"), ("inf", "NaN or inf"), ("empty", "cannot read"), ("png", ".exr or .hdr"),
])
def test_bad_probes_are_rejected_with_one_line(tmp_path, kind, words):
    grid = LightGrid(16, 32)
    img = np.ones((16, 32, 3), np.float32)
    path = tmp_path / f"{kind}.exr"
    if kind == "square":
        _write_float_exr(path, np.ones((20, 20, 3), np.float32))
    elif kind in ("nan", "inf"):
        img[3, 4, 1] = np.nan if kind == "nan" else np.inf
        _write_float_exr(path, img)
    elif kind == "empty":
        path.write_bytes(b"")
    else:
        path = tmp_path / "probe.png"
        path.write_bytes(b"\x89PNG\r\n")
    with pytest.raises(LtraceError) as err:
        prepare_probe(path, grid)
    msg = str(err.value)
    assert "\n" not in msg and words in msg and str(path) in msg


def test_all_negative_noise_probe_is_reported_with_its_clamped_count(tmp_path):
    rng = np.random.default_rng(1)
    noise = -np.abs(rng.normal(0.0, 1e-3, (16, 32, 3))).astype(np.float32) - 1e-6
    path = tmp_path / "noise.exr"
    _write_float_exr(path, noise)
    with pytest.raises(LtraceError) as err:
        prepare_probe(path, LightGrid(8, 16))
    msg = str(err.value)
    assert "\n" not in msg and "no positive radiance" in msg and f"{noise.size} negative values clamped" in msg


def test_partly_negative_probe_counts_clamped_values_and_keeps_the_rest(tmp_path):
    img = np.full((16, 32, 3), 2.0, np.float32)
    img[0, :5, 0] = -1e-3                               # 5 DWAB-style undershoots
    path = tmp_path / "dwab.exr"
    _write_float_exr(path, img)
    probe = prepare_probe(path, LightGrid(16, 32))
    assert probe.negatives_clamped == 5 and probe.min_value == pytest.approx(-1e-3)
    assert probe.light.min() == 0.0 and probe.source_size == (16, 32)


def test_resolve_probe_cwd_then_env_folders(tmp_path, monkeypatch):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "cwd"
    for d in (a, b, c):
        d.mkdir()
    (b / "city.exr").write_bytes(b"x")
    monkeypatch.setenv("LTRACE_PROBES", f"{a}{__import__('os').pathsep}{b}")
    assert resolve_probe("city.exr", cwd=c) == b / "city.exr"
    (c / "city.exr").write_bytes(b"y")
    assert resolve_probe("city.exr", cwd=c) == c / "city.exr"          # current folder first
    with pytest.raises(LtraceError, match=r"not found \(looked in .*cwd.*a.*b"):
        resolve_probe("forest.exr", cwd=c)
    with pytest.raises(LtraceError, match="does not exist"):
        resolve_probe(tmp_path / "nowhere" / "x.exr")


@pytest.mark.data
@pytest.mark.skipif(not PROBES.exists(), reason="needs $LTRACE_DATA/probes")
def test_real_probe_by_bare_name_keeps_its_power_on_the_grid(monkeypatch, tmp_path):
    monkeypatch.setenv("LTRACE_PROBES", str(PROBES / "blender_studiolights"))
    path = resolve_probe("city.exr", cwd=tmp_path)
    grid = LightGrid(16, 32)
    probe = prepare_probe(path, grid, rotate_deg=45.0)
    assert probe.source_size == (512, 1024) and probe.name == "city"
    src = prepare_probe(path, LightGrid(512, 1024)).light          # identity resampling at source size
    power = lambda light, g: float((light * g.solid_angles[:, None]).sum())   # noqa: E731
    assert power(probe.light, grid) == pytest.approx(power(src, LightGrid(512, 1024)), rel=1e-4)


@pytest.mark.data
@pytest.mark.skipif(not PROBES.exists(), reason="needs $LTRACE_DATA/probes")
def test_real_dwab_probe_reports_its_clamped_negatives():
    from ltcli.io.images import read_linear

    path = PROBES / "blender_studiolights" / "forest.exr"
    raw = read_linear(path)[..., :3]
    probe = prepare_probe(path, LightGrid(16, 32))
    assert probe.negatives_clamped == int((raw < 0).sum()) > 0
    assert probe.min_value == pytest.approx(float(raw.min())) and probe.light.min() >= 0.0


def test_olat_texels_parse_and_light_one_texel():
    grid = LightGrid(16, 32)
    assert parse_texels("37, 2:5,37", grid) == [37, 2 * 32 + 5]
    for bad in ("512", "16:0", "a", ","):
        with pytest.raises(LtraceError):
            parse_texels(bad, grid)
    light = olat_light(grid, 37, 5.0)
    assert light.sum() == pytest.approx(15.0) and light[37].tolist() == [5.0, 5.0, 5.0]
    # an OLAT render of a normal facing the texel: rho/pi * I * cos(0) * dOmega_k
    d = grid.directions[37]
    out = _render(d[None], np.array([0.6, 0.6, 0.6]), light, grid)
    assert out[0, 0] == pytest.approx(0.6 / np.pi * 5.0 * grid.solid_angles[37], rel=1e-9)


def test_exposure_rules_on_known_lights():
    grid = LightGrid(16, 32)
    gray = lambda v: np.full((grid.n, 3), v)           # noqa: E731  (luma of gray v is 0.9999 v)
    learned, a, b = gray(2.0), gray(4.0), gray(1.0)
    assert exposure.exposure_scales("none", [a, b], grid) == [1.0, 1.0]
    np.testing.assert_allclose(exposure.exposure_scales("match-mean", [a, b], grid, learned), [0.5, 2.0])
    np.testing.assert_allclose(exposure.exposure_scales("match-learned", [a, b], grid, learned), [0.8, 0.8])
    np.testing.assert_allclose(exposure.exposure_scales("paper", [a, b], grid, learned), [0.64, 0.64])
    # solid-angle weighting: a learned light only in the top row has sum(Y dOmega)/4pi of it,
    # while the paper's plain texel sums count the (tiny) polar texels like the equator's
    top = np.zeros((grid.n, 3))
    top[:grid.w] = 1.0
    omega0 = grid.solid_angles[:grid.w].sum()
    np.testing.assert_allclose(exposure.exposure_scales("match-mean", [gray(1.0)], grid, top),
                               [omega0 / (4 * np.pi)], rtol=1e-9)
    np.testing.assert_allclose(exposure.exposure_scales("paper", [gray(1.0)], grid, top),
                               [(grid.w / grid.n) ** 2], rtol=1e-9)
    with pytest.raises(LtraceError, match="needs the learned light"):
        exposure.exposure_scales("match-mean", [a], grid)
    with pytest.raises(LtraceError, match="--exposure must be one of"):
        exposure.exposure_scales("auto", [a], grid, learned)


def test_contact_sheet_places_view_x_probe_tiles(tmp_path):
    from ltcli.io.images import read_linear
    from ltcli.relight.sheet import GAP, contact_sheet, probe_swatch

    vals = [[0.1, 0.4, 0.9], [0.2, 0.5, 0.7]]          # view i under probe j: constant gray
    rows = [[np.full((40, 60, 3), v, np.float32) for v in r] for r in vals]
    header = [probe_swatch(np.full((8 * 16, 3), 3.0), 8, 16, 60) for _ in range(3)]
    assert header[0].shape == (24, 48, 3) and np.allclose(header[0] * 0.9999, 1.0)   # 99th-pct luma -> 1
    sheet = contact_sheet(tmp_path / "sheet.png", rows, header, tile=64)
    assert sheet.shape == (GAP * 4 + 24 + 2 * 40, GAP * 4 + 3 * 60, 3)
    png = read_linear(tmp_path / "sheet.png")
    for i, r in enumerate(vals):
        for j, v in enumerate(r):
            y = GAP * (i + 2) + 24 + 40 * i + 20
            x = GAP * (j + 1) + 60 * j + 30
            assert png[y, x, 0] == pytest.approx(v, abs=0.01)
