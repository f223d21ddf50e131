"""Light probes: validation, exact area resampling, rotation about +Z, real Blender/NeRFactor probes."""

from pathlib import Path

import numpy as np
import pytest

from ltcli import lights
from ltcli.errors import LtraceError
from ltcli.io import exr, images, probes
from ltcli.paths import data_root

DATA = data_root()
BLENDER = DATA / "probes" / "blender_studiolights"
NERFACTOR = DATA / "probes" / "nerfactor_16x32"
PROBE_NAMES = ["city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset"]


def _power(img: np.ndarray) -> np.ndarray:
    """sum(L * Omega) per channel (3,), the exact solid angles of lights.py."""
    om = lights.texel_solid_angles(img.shape[0], img.shape[1])
    return (img.astype(np.float64) * om[:, :, None]).sum(axis=(0, 1))


def test_read_probe_validates(tmp_path: Path):
    img = np.ones((8, 16, 3), np.float32)
    img[2, 3, 1] = -1e-3
    img[5, 9, 0] = -2e-3
    p = tmp_path / "p.exr"
    exr.write_rgb_exr(p, img, preview=False)
    out, rep = probes.read_probe_report(p)
    assert out.shape == (8, 16, 3) and out.dtype == np.float32 and out.min() == 0.0
    assert rep.negatives_clamped == 2 and rep.min_value == pytest.approx(-2e-3)
    exr.write_rgb_exr(tmp_path / "sq.exr", np.ones((8, 8, 3), np.float32), preview=False)
    with pytest.raises(probes.ProbeError, match="2:1"):
        probes.read_probe(tmp_path / "sq.exr")
    with pytest.raises(LtraceError, match="NaN or inf"):
        probes.validate_probe(np.full((2, 4, 3), np.inf, np.float32))
    with pytest.raises(LtraceError, match="empty"):
        probes.validate_probe(np.zeros((0, 0, 3), np.float32))
    with pytest.raises(LtraceError, match=".exr or .hdr"):
        probes.read_probe(tmp_path / "p.png")


def test_hdr_probe_reads_linear_and_truncated_fails(tmp_path: Path):
    img = np.random.default_rng(0).random((64, 128, 3)).astype(np.float32) * 50
    p = tmp_path / "p.hdr"
    images.write_image(p, img)
    back = probes.read_probe(p)
    # RGBE: one shared exponent, 8-bit mantissas -> error below 2^-7 of the pixel's largest channel
    assert (np.abs(back - img) <= img.max(axis=2, keepdims=True) * 2 ** -7).all()
    t = tmp_path / "t.hdr"
    t.write_bytes(p.read_bytes()[: p.stat().st_size * 3 // 4])
    with pytest.raises(LtraceError, match="t.hdr"):
        probes.read_probe(t)


def test_box_is_exact_block_mean_when_sizes_divide():
    img = np.random.default_rng(1).random((64, 128, 3)).astype(np.float32) * 7
    out = probes.resample_probe(img, 16, 32, filter="box")
    block = img.astype(np.float64).reshape(16, 4, 32, 4, 3).mean(axis=(1, 3))
    assert np.abs(out - block).max() < 1e-5


@pytest.mark.parametrize("hw", [(16, 32), (13, 26), (7, 14), (1, 2), (64, 128), (100, 200)])
def test_hot_texel_energy_preserved_any_size(hw):
    """A one-texel sun: the image mean (box) and sum(L*Omega) (sphere) survive any resize."""
    img = np.zeros((60, 120, 3), np.float32)
    img[7, 33] = [1000.0, 500.0, 1.0]
    h, w = hw
    box = probes.resample_probe(img, h, w, filter="box")
    assert np.allclose(box.mean(axis=(0, 1)), img.mean(axis=(0, 1)), rtol=1e-5)
    sph = probes.resample_probe(img, h, w)
    assert np.allclose(_power(sph), _power(img), rtol=1e-5)
    assert sph.min() >= 0 and box.min() >= 0


def test_sphere_resampling_keeps_constant_and_upsample_is_exact():
    const = np.full((32, 64, 3), 2.5, np.float32)
    assert np.allclose(probes.resample_probe(const, 7, 14), 2.5, rtol=1e-6)
    small = np.random.default_rng(2).random((4, 8, 3)).astype(np.float32)
    up = probes.resample_probe(small, 12, 24)           # each texel splits into exact 3x3 copies
    assert np.allclose(up, np.repeat(np.repeat(small, 3, 0), 3, 1), rtol=1e-6)


def test_resample_rejects_bad_sizes():
    with pytest.raises(probes.ProbeError, match="2:1"):
        probes.resample_probe(np.ones((8, 16, 3), np.float32), 4, 4)
    with pytest.raises(probes.ProbeError, match="filter"):
        probes.resample_probe(np.ones((8, 16, 3), np.float32), 4, 8, filter="lanczos3")


@pytest.mark.parametrize("hw", [(16, 32), (32, 64)])
def test_rotate_plus_90_moves_plus_x_to_plus_y(hw):
    h, w = hw
    img = np.zeros((h, w, 3), np.float32)
    r, c = lights.direction_to_texel(np.array([1.0, 0.0, 0.0]), h, w)
    img[r, c] = 100.0
    rot = probes.rotate_probe(img, 90.0)
    r2, c2 = lights.direction_to_texel(np.array([0.0, 1.0, 0.0]), h, w)
    assert rot[r2, c2, 0] == 100.0 and rot.sum() == img.sum()
    back = probes.rotate_probe(rot, -90.0)
    assert np.array_equal(back, img)
    # 45 deg is a whole number of texels here (w/8): the hot texel lands exactly on the
    # texel of the direction at azimuth 45 deg.
    rot45 = probes.rotate_probe(img, 45.0)
    r3, c3 = lights.direction_to_texel(np.array([1.0, 1.0, 0.0]) / np.sqrt(2), h, w)
    assert rot45[r3, c3, 0] == pytest.approx(100.0)


def test_rotate_fractional_preserves_rows_and_matches_direction():
    img = np.zeros((16, 32, 3), np.float32)
    img[8, 16] = 1.0                                    # u = 0.515625
    rot = probes.rotate_probe(img, 360.0 / 32 * 0.25)   # a quarter texel
    assert np.allclose(rot.sum(axis=1), img.sum(axis=1))
    # centroid of the moved content in u shifts by -0.25 texel (+phi)
    cols = np.arange(32)
    assert (rot[8, :, 0] * cols).sum() == pytest.approx(16 - 0.25)


needs_probes = pytest.mark.skipif(not (BLENDER.is_dir() and NERFACTOR.is_dir()), reason="no ../shared/data probes")


@needs_probes
@pytest.mark.data
def test_real_blender_probes_read_and_resample_exactly():
    total_neg = 0
    for name in PROBE_NAMES:
        img, rep = probes.read_probe_report(BLENDER / f"{name}.exr")
        assert img.shape == (512, 1024, 3) and img.min() >= 0
        assert rep.min_value >= -3e-3                   # DWAB leaves tiny negatives only
        total_neg += rep.negatives_clamped
        small = probes.resample_probe(img, 16, 32)
        assert np.allclose(_power(small), _power(img), rtol=1e-5)
    assert total_neg > 0                                # the DWAB negatives are really there


@needs_probes
@pytest.mark.data
def test_nerfactor_probes_are_tent_downsampled_blender_probes():
    """Measured facts written in probes.py: same orientation; NeRFactor's tent filter (not area);
    per-probe global scale for some. Asserted with margins below the measured values."""
    for name in PROBE_NAMES:
        full = probes.read_probe(BLENDER / f"{name}.exr")
        nf = probes.read_probe(NERFACTOR / f"{name}.hdr")
        assert nf.shape == (16, 32, 3)
        tent = probes.resample_probe(full, 16, 32, filter="nerfactor")
        corr = [np.corrcoef(np.roll(tent, s, axis=1).ravel(), nf.ravel())[0, 1] for s in range(32)]
        assert int(np.argmax(corr)) == 0, name          # no azimuth offset between the two sets
        assert corr[0] > 0.97, (name, corr[0])
        box = probes.resample_probe(full, 16, 32, filter="box")
        assert corr[0] >= np.corrcoef(box.ravel(), nf.ravel())[0, 1] - 1e-3, name
    city_full = probes.read_probe(BLENDER / "city.exr")
    city_nf = probes.read_probe(NERFACTOR / "city.hdr")
    tent = probes.resample_probe(city_full, 16, 32, filter="nerfactor")
    assert np.corrcoef(tent.ravel(), city_nf.ravel())[0, 1] > 0.999
    ratio = probes.read_probe(NERFACTOR / "studio.hdr").mean() / probes.read_probe(BLENDER / "studio.exr").mean()
    assert 0.4 < ratio < 0.55                           # studio: a global scale of about 0.47
