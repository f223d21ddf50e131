"""The lat-long convention and the light grid, against closed forms."""

import numpy as np
import pytest

from ltcli.lights import (LightGrid, direction_to_texel, direction_to_uv, texel_solid_angles,
                          uv_to_direction)


@pytest.mark.parametrize("h,w", [(1, 1), (16, 32), (7, 13), (256, 512)])
def test_solid_angles_sum_to_4pi(h, w):
    assert texel_solid_angles(h, w).sum() == pytest.approx(4 * np.pi, rel=1e-12)


def test_solid_angle_matches_numerical_integral():
    # integral of sin(theta) dtheta dphi over one texel, by midpoint rule with many samples
    h, w, i = 16, 32, 3
    th = np.linspace(np.pi * i / h, np.pi * (i + 1) / h, 100001)
    mid = 0.5 * (th[1:] + th[:-1])
    numeric = np.sum(np.sin(mid) * np.diff(th)) * 2 * np.pi / w
    assert texel_solid_angles(h, w)[i, 0] == pytest.approx(numeric, rel=1e-9)


def test_named_directions():
    # Blender / NeRFactor convention: top row is +Z, centre faces +X, u=0.25 faces +Y
    uv = direction_to_uv(np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, -1, 0], [-1, 0, 1e-9]]))
    assert uv[0, 1] == pytest.approx(0.0)
    assert uv[1] == pytest.approx([0.5, 0.5])
    assert uv[2] == pytest.approx([0.25, 0.5])
    assert uv[3] == pytest.approx([0.75, 0.5])
    assert uv[4, 0] in (pytest.approx(0.0, abs=1e-9), pytest.approx(1.0, abs=1e-9))


def test_round_trip_random_directions():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(10000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    back = uv_to_direction(direction_to_uv(d))
    assert np.abs(back - d).max() < 1e-12


def test_texel_of_texel_centre_is_itself():
    g = LightGrid(16, 32)
    row, col = direction_to_texel(g.directions, 16, 32)
    assert np.array_equal(row * 32 + col, np.arange(g.n))


def test_nerfactor_gen_light_xyz_agrees():
    # NeRFactor: lat from pi/2 to -pi/2 (rows), lng from pi to -pi (columns), texel centres
    h, w = 16, 32
    lat = np.linspace(np.pi / 2, -np.pi / 2, h + 1)
    lat = 0.5 * (lat[1:] + lat[:-1])
    lng = np.linspace(np.pi, -np.pi, w + 1)
    lng = 0.5 * (lng[1:] + lng[:-1])
    lng, lat = np.meshgrid(lng, lat)
    xyz = np.stack([np.cos(lat) * np.cos(lng), np.cos(lat) * np.sin(lng), np.sin(lat)], -1)
    assert np.abs(xyz - LightGrid(h, w).directions.reshape(h, w, 3)).max() < 1e-12


def test_parse_rejects_garbage():
    assert LightGrid.parse("8x16").n == 128
    with pytest.raises(ValueError):
        LightGrid.parse("16by32")
