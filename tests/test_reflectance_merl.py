"""MERL .binary reader on a tiny file written here byte by byte in the published layout."""

import math
import struct

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.reflectance.merl import MERL_SCALE, read_merl, read_merl_folder
from ltcli.reflectance.rusink import rusinkiewicz, rusinkiewicz_to_local


def _write(path, dims, values):
    """values: function (channel, i_h, i_d, i_phi) -> stored double."""
    nh, nd, nphi = dims
    with open(path, "wb") as f:
        f.write(struct.pack("<3i", *dims))
        for c in range(3):
            for ih in range(nh):
                for idd in range(nd):
                    for ip in range(nphi):
                        f.write(struct.pack("<d", values(c, ih, idd, ip)))


def _stored(c, ih, idd, ip):
    if ih == 0 and idd == 3 and ip == 5:
        return -1.0                         # no measurement
    return (c + 1) * 1000.0 + ih * 100 + idd * 10 + ip


def test_reader_layout_scales_and_bins(tmp_path):
    dims = (4, 5, 8)
    _write(tmp_path / "tiny.binary", dims, _stored)
    brdf = read_merl(tmp_path / "tiny.binary")
    assert brdf.shape == dims and brdf.name == "tiny"
    assert not brdf.valid[0, 3, 5] and brdf.valid.sum() == 4 * 5 * 8 - 1
    # every bin centre, mapped to directions and back through the Rusinkiewicz transform
    centres = brdf.bin_centres()
    wi, wo = rusinkiewicz_to_local(centres)
    r = rusinkiewicz(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), wi, wo)
    got = brdf.lookup(r).numpy()
    ih, idd, ip = np.meshgrid(np.arange(4), np.arange(5), np.arange(8), indexing="ij")
    for c in range(3):
        want = ((c + 1) * 1000.0 + ih * 100 + idd * 10 + ip) * MERL_SCALE[c]
        want[0, 3, 5] = 0.0
        np.testing.assert_allclose(got[..., c], want, rtol=1e-6)
    # theta_h bins are square-root spaced: theta_h = (pi/2) * (1.5/4)^2 falls in bin 1, not bin 0
    th = torch.tensor([[0.1, (math.pi / 2) * (1.5 / 4) ** 2, 0.2]], dtype=torch.float64)
    assert brdf.bin_index(th)[0].item() == 1
    # reciprocity: phi_d + pi hits the same bin
    r2 = r.clone()
    r2[..., 0] += math.pi
    np.testing.assert_array_equal(brdf.lookup(r2).numpy(), got)


def test_reader_rejects_bad_files(tmp_path):
    (tmp_path / "short.binary").write_bytes(b"\x00\x01")
    with pytest.raises(LtraceError, match="header"):
        read_merl(tmp_path / "short.binary")
    _write(tmp_path / "trunc.binary", (2, 2, 2), lambda *a: 1.0)
    data = (tmp_path / "trunc.binary").read_bytes()
    (tmp_path / "trunc.binary").write_bytes(data[:-8])
    with pytest.raises(LtraceError, match="bytes"):
        read_merl(tmp_path / "trunc.binary")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LtraceError, match="no MERL"):
        read_merl_folder(tmp_path / "empty")
    with pytest.raises(LtraceError, match="not found"):
        read_merl_folder(tmp_path / "nope")
