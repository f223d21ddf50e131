"""Mesh -> grid signed distance against analytic truths (a box, two overlapping boxes)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from ltcli.errors import LtraceError
from ltcli.sdf.analytic import Box, Union
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import chord_midpoints, fit_mesh_grid, fitted_bound, lost_fraction, mesh_to_grid


def _check(mesh, truth, res=48):
    g = mesh_to_grid(mesh, res=res, bound=1.0, band=3)
    pts = GridSDF.grid_points(res, 1.0)
    want = truth(pts).numpy().reshape(res, res, res)
    got = g.values.numpy()
    h = g.voxel
    near = np.abs(want) <= 3 * h
    # exact in the band (inside the union the distance to buried faces may be smaller: sign only)
    out = near & (want > 0)
    np.testing.assert_allclose(got[out], want[out], atol=1e-6)
    assert (np.sign(got[np.abs(want) > 1e-9]) == np.sign(want[np.abs(want) > 1e-9])).all()
    far = (want > 3 * h)
    assert (got[far] <= want[far] + 1e-6).all()  # a lower bound ...
    assert (got[far] >= want[far] - math.sqrt(3) * h - 1e-6).all()  # ... within sqrt(3) voxels
    return g


def test_box_mesh_matches_box_sdf():
    mesh = trimesh.creation.box(extents=(0.8, 0.5, 0.6))
    _check(mesh, Box(half=(0.4, 0.25, 0.3)))


def test_overlapping_closed_parts_give_the_union():
    a = trimesh.creation.box(extents=(0.8, 0.4, 0.4))
    b = trimesh.creation.box(extents=(0.4, 0.8, 0.4))
    b.apply_translation((0.1, 0.1, 0.1))
    mesh = trimesh.util.concatenate([a, b])
    _check(mesh, Union(Box(half=(0.4, 0.2, 0.2)), Box(center=(0.1, 0.1, 0.1), half=(0.2, 0.4, 0.2))))


def test_open_or_oversized_meshes_are_refused():
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    open_mesh = trimesh.Trimesh(box.vertices, box.faces[:-1])
    assert not open_mesh.is_watertight
    with pytest.raises(LtraceError):
        mesh_to_grid(open_mesh, res=16)
    with pytest.raises(LtraceError):
        mesh_to_grid(trimesh.creation.box(extents=(3, 3, 3)), res=16)


def test_fitted_grid_resolution_follows_the_thinnest_part():
    """A 0.012-thick plate: its chord midpoints lie inside it, those of the two large faces (~95 %)
    on its mid-plane (exact); a grid whose
    voxel is twice the thickness loses most of them, and ``fit_mesh_grid`` raises the resolution
    until at most 1 % are lost. The fitted cube holds the mesh with its margin."""
    plate = trimesh.creation.box(extents=(0.5, 0.5, 0.012))
    mids = chord_midpoints(plate, n=3000)
    assert len(mids) > 2900 and np.abs(mids[:, 2]).max() < 0.006 and np.mean(np.abs(mids[:, 2]) < 1e-4) > 0.9
    b = fitted_bound(plate, 32)
    assert 0.25 < b < 0.3 and b == pytest.approx(0.25 * (1 + 6 / 31))
    coarse = mesh_to_grid(plate, res=32, bound=b)
    assert coarse.voxel > 0.012 and lost_fraction(coarse, mids) > 0.5
    grid, info = fit_mesh_grid(plate, resolutions=(32, 64, 96, 128))
    assert info["res"] == grid.res > 32 and info["lost"] <= 0.01 and info["tried"]["32"] > 0.5
    assert lost_fraction(grid, mids) <= 0.01
