"""Images: sRGB curve against IEC 61966-2-1, PNG round trips, bad files."""

from pathlib import Path

import numpy as np
import pytest

from ltcli.errors import LtraceError
from ltcli.io import images
from ltcli.paths import data_root


def test_srgb_matches_standard_at_known_points():
    # IEC 61966-2-1: decode x/12.92 up to 0.04045, ((x+0.055)/1.055)^2.4 above.
    assert images.srgb_to_linear(np.array(0.0)) == 0.0
    assert images.srgb_to_linear(np.array(1.0)) == pytest.approx(1.0, abs=1e-15)
    assert images.srgb_to_linear(np.array(0.04045)) == pytest.approx(0.04045 / 12.92, rel=1e-15)
    assert images.srgb_to_linear(np.array(0.5)) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, rel=1e-15)
    assert images.srgb_to_linear(np.array(0.5)) == pytest.approx(0.21404114, abs=1e-8)
    assert images.linear_to_srgb(np.array(0.0031308)) == pytest.approx(0.0031308 * 12.92, rel=1e-15)
    assert images.linear_to_srgb(np.array(0.18)) == pytest.approx(1.055 * 0.18 ** (1 / 2.4) - 0.055, rel=1e-15)
    assert images.linear_to_srgb(np.array(1.0)) == pytest.approx(1.0, abs=1e-15)
    # The two branches meet (continuity to the precision of the published constants).
    lo = 0.04045 / 12.92
    hi = ((0.04045 + 0.055) / 1.055) ** 2.4
    assert abs(lo - hi) < 1e-7


def test_srgb_functions_are_inverse():
    x = np.linspace(-0.5, 2.0, 100001)
    assert np.abs(images.linear_to_srgb(images.srgb_to_linear(x)) - x).max() < 1e-6
    assert np.abs(images.srgb_to_linear(images.linear_to_srgb(x)) - x).max() < 1e-6
    x32 = x.astype(np.float32)
    assert images.srgb_to_linear(x32).dtype == np.float32
    assert images.linear_to_srgb(np.arange(3)).dtype == np.float64


def test_png_8bit_roundtrip_bit_exact(tmp_path: Path):
    codes = np.arange(256, dtype=np.uint8)
    img = np.stack([codes.reshape(16, 16), codes[::-1].reshape(16, 16), np.roll(codes, 7).reshape(16, 16)], -1)
    for c in (1, 3, 4):
        arr = np.concatenate([img, img[:, :, :1]], -1)[:, :, :c] if c == 4 else img[:, :, :c]
        p = tmp_path / f"c{c}.png"
        images.write_png(p, arr.astype(np.float32) / 255.0, srgb_encode=False)
        back = images.read_image(p)
        assert back.shape == (16, 16, c) and back.dtype == np.float32
        assert np.array_equal(np.round(back * 255).astype(np.uint8), arr)


def test_png_encodes_linear_and_read_linear_decodes(tmp_path: Path):
    lin = np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8)
    p = tmp_path / "lin.png"
    images.write_png(p, lin)                      # (H, W) accepted
    enc = images.read_image(p)[:, :, 0]
    expect = np.round(images.linear_to_srgb(lin.astype(np.float64)) * 255) / 255
    assert np.abs(enc - expect).max() < 1e-6
    dec = images.read_linear(p)[:, :, 0]
    assert np.abs(dec - lin).max() < 0.5 * 0.0130  # half an 8-bit step at the steepest point


def test_png_16bit_and_clipping(tmp_path: Path):
    x = np.array([[-1.0, 0.25, 0.5, np.inf, 2.0]], dtype=np.float32)
    p = tmp_path / "x.png"
    images.write_png(p, x, srgb_encode=False, bits=16)
    back = images.read_image(p)[0, :, 0]
    assert np.allclose(back, [0.0, round(0.25 * 65535) / 65535, round(0.5 * 65535) / 65535, 1.0, 1.0], atol=1e-7)


def test_read_linear_leaves_alpha_and_float_files(tmp_path: Path):
    rgba = np.full((4, 4, 4), 0.5, dtype=np.float32)
    p = tmp_path / "a.png"
    images.write_png(p, rgba, srgb_encode=False)
    lin = images.read_linear(p)
    assert lin[0, 0, 3] == pytest.approx(128 / 255)                  # alpha untouched
    assert lin[0, 0, 0] == pytest.approx(images.srgb_to_linear(np.array(128 / 255)), abs=1e-6)
    hdr = tmp_path / "x.hdr"
    val = np.full((4, 8, 3), 3.5, dtype=np.float32)
    images.write_image(hdr, val)
    assert np.allclose(images.read_linear(hdr), 3.5)                 # float file: as stored


def test_write_image_exr_by_extension(tmp_path: Path):
    img = np.random.default_rng(1).random((5, 7, 3)).astype(np.float32) * 10
    p = tmp_path / "img.exr"
    images.write_image(p, img)
    assert np.array_equal(images.read_image(p), img)
    assert (tmp_path / "img.png").is_file()                           # preview beside the EXR
    assert p.stat().st_mode & 0o777 == 0o644                          # not mkstemp's 0600


def test_truncated_and_garbled_files_raise(tmp_path: Path):
    good = tmp_path / "g.png"
    images.write_png(good, np.random.default_rng(0).random((64, 64, 3)).astype(np.float32))
    data = good.read_bytes()
    trunc = tmp_path / "t.png"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(LtraceError, match="t.png"):
        images.read_image(trunc)
    garbled = tmp_path / "x.jpg"
    garbled.write_bytes(b"not an image at all" * 5)
    with pytest.raises(LtraceError, match="x.jpg"):
        images.read_linear(garbled)
    with pytest.raises(LtraceError, match="not found"):
        images.read_image(tmp_path / "missing.png")


def test_bad_writes_raise_and_leave_nothing(tmp_path: Path):
    p = tmp_path / "n.png"
    with pytest.raises(LtraceError, match="NaN"):
        images.write_png(p, np.full((2, 2), np.nan, dtype=np.float32))
    with pytest.raises(LtraceError, match="shape"):
        images.write_png(p, np.zeros((2, 2, 5), dtype=np.float32))
    with pytest.raises(LtraceError, match="does not exist"):
        images.write_png(tmp_path / "no" / "x.png", np.zeros((2, 2), dtype=np.float32))
    assert list(tmp_path.iterdir()) == []


DATA = data_root()
LEGO = DATA / "multiview" / "nerf_synthetic_lego_400" / "train" / "r_0.png"


@pytest.mark.data
@pytest.mark.skipif(not LEGO.is_file(), reason="no ../shared/data lego")
def test_real_rgba_png_matches_pillow_unpremultiplied():
    """NeRF-synthetic RGBA PNG: values as stored (straight alpha), bit-exact against Pillow."""
    from PIL import Image

    ref = np.asarray(Image.open(LEGO).convert("RGBA"))
    ours = images.read_image(LEGO)
    assert ours.shape == ref.shape
    assert np.array_equal(np.round(ours * 255).astype(np.uint8), ref)
    soft = (ref[..., 3] > 0) & (ref[..., 3] < 255)
    assert soft.any()                       # edge pixels with partial alpha exist and were not premultiplied
