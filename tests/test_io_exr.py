"""EXR: many named channels bit-exact, attributes, overflow and corrupt files."""

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from ltcli.errors import LtraceError
from ltcli.io import exr


def _vis_channels(h: int, w: int, n: int, dtype) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    names = exr.texel_channel_names(n)
    return {name: (rng.random((h, w)) * 4 - 2).astype(dtype) for name in names}


@pytest.mark.parametrize("half", [True, False])
def test_512_channels_roundtrip_bit_exact(tmp_path: Path, half: bool):
    chans = _vis_channels(6, 5, 512, np.float16 if half else np.float32)
    p = tmp_path / "vis.exr"
    exr.write_exr(p, chans, half=half, attrs={"ltrace.light_h": 16, "ltrace.light_w": 32})
    back, attrs = exr.read_exr(p)
    assert list(back) == [f"vis.{k:03d}" for k in range(512)]
    for name, arr in chans.items():
        assert back[name].dtype == np.float32
        assert np.array_equal(back[name], arr.astype(np.float32)), name
    assert attrs == {"ltrace.light_h": 16, "ltrace.light_w": 32}
    # An independent reader (OIIO) sees all 512 channels with the stored pixel type.
    spec = oiio.ImageInput.open(str(p)).spec()
    assert spec.nchannels == 512 and spec.format == (oiio.TypeHalf if half else oiio.TypeFloat)
    assert spec.getattribute("compression") == "zip"


def test_texel_channel_names_sort_in_index_order():
    names = exr.texel_channel_names(2048)
    assert names[0] == "vis.0000" and names == sorted(names)
    assert exr.texel_channel_names(3, prefix="occ") == ["occ.000", "occ.001", "occ.002"]


def test_attrs_roundtrip_types(tmp_path: Path):
    attrs = {"ltrace.light_h": 16, "ltrace.neg": -(2 ** 31), "ltrace.scale": 0.75,
             "ltrace.tiny": 2.0 ** -100, "ltrace.note": "sphere-traced, eps=1e-4"}
    p = tmp_path / "a.exr"
    exr.write_exr(p, {"Y": np.ones((2, 3), np.float32)}, attrs=attrs)
    _, back = exr.read_exr(p)
    assert back == attrs
    assert type(back["ltrace.light_h"]) is int and type(back["ltrace.note"]) is str
    exr.write_exr(p, {"Y": np.ones((2, 3), np.float32)}, attrs={"x": 0.1})
    assert exr.read_exr(p)[1]["x"] == float(np.float32(0.1))       # documented: 32-bit floats


@pytest.mark.parametrize("bad", [{"big": 2 ** 40}, {"lst": [1, 2]}, {"flag": True}, {"inf": float("inf")},
                                 {"compression": "x"}, {"huge": 1e300}])
def test_bad_attrs_rejected(tmp_path: Path, bad):
    p = tmp_path / "b.exr"
    with pytest.raises(LtraceError):
        exr.write_exr(p, {"Y": np.ones((2, 2), np.float32)}, attrs=bad)
    assert not p.exists()


def test_half_overflow_rejected_not_inf(tmp_path: Path):
    p = tmp_path / "o.exr"
    data = {"R": np.array([[1.0, 65504.0]], np.float32), "G": np.array([[1.0, 70000.0]], np.float32)}
    with pytest.raises(LtraceError, match="65504"):
        exr.write_exr(p, data, half=True)
    assert not p.exists()
    exr.write_exr(p, data, half=False)
    assert exr.read_exr(p)[0]["G"][0, 1] == 70000.0
    with pytest.raises(LtraceError, match="float32"):
        exr.write_exr(p, {"R": np.array([[1e39]])}, half=False)      # float64 beyond float32: not inf
    exr.write_exr(p, {"R": data["R"]}, half=True)                   # exactly the half max is fine
    assert exr.read_exr(p)[0]["R"][0, 1] == 65504.0


def test_bad_channels_rejected(tmp_path: Path):
    p = tmp_path / "c.exr"
    with pytest.raises(LtraceError, match="2-D"):
        exr.write_exr(p, {"V": np.zeros((4, 4, 8), np.float32)})     # the (H,W,N) trap
    with pytest.raises(LtraceError, match="shape"):
        exr.write_exr(p, {"A": np.zeros((2, 2)), "B": np.zeros((2, 3))})
    with pytest.raises(LtraceError, match="NaN"):
        exr.write_exr(p, {"A": np.array([[np.nan]])})
    with pytest.raises(LtraceError, match="compression"):
        exr.write_exr(p, {"A": np.zeros((2, 2))}, compression="jpeg")
    assert list(tmp_path.iterdir()) == []


def test_truncated_and_garbled_exr_raise(tmp_path: Path):
    p = tmp_path / "g.exr"
    exr.write_exr(p, {"R": np.random.default_rng(0).random((64, 64)).astype(np.float32)}, half=False)
    data = p.read_bytes()
    for cut in (10, len(data) // 2):
        t = tmp_path / f"t{cut}.exr"
        t.write_bytes(data[: len(data) - cut])
        with pytest.raises(LtraceError, match=t.name):
            exr.read_exr(t)
    g = tmp_path / "garbage.exr"
    g.write_bytes(b"\x76\x2f\x31\x01" + b"\xff" * 50)
    with pytest.raises(LtraceError, match="garbage.exr"):
        exr.read_rgb_exr(g)
    with pytest.raises(LtraceError, match="not found"):
        exr.read_exr(tmp_path / "none.exr")


def test_rgb_exr_roundtrip_order_and_preview(tmp_path: Path):
    img = np.random.default_rng(2).random((4, 6, 4)).astype(np.float32) * 100
    p = tmp_path / "rgba.exr"
    exr.write_rgb_exr(p, img)
    chans, _ = exr.read_exr(p)
    assert list(chans) == ["A", "B", "G", "R"]                        # stored sorted by name
    assert np.array_equal(exr.read_rgb_exr(p), img)                   # reordered to R, G, B, A
    assert (tmp_path / "rgba.png").is_file()
    exr.write_rgb_exr(tmp_path / "y.exr", img[:, :, 0], half=True, preview=False)
    y = exr.read_rgb_exr(tmp_path / "y.exr")
    assert y.shape == (4, 6, 1) and np.array_equal(y[:, :, 0], img[:, :, 0].astype(np.float16).astype(np.float32))
    assert not (tmp_path / "y.png").exists()
    with pytest.raises(LtraceError, match="no R,G,B"):
        exr.write_exr(tmp_path / "v.exr", {"vis.000": np.zeros((2, 2))})
        exr.read_rgb_exr(tmp_path / "v.exr")
