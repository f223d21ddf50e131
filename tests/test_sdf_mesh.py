"""Mesh -> grid signed distance against analytic truths (a box, two overlapping boxes)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from ltcli.errors import LtraceError
from ltcli.sdf.analytic import Box, Union
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import mesh_to_grid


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
