"""Mesh metrics against closed forms: concentric spheres, a mesh against itself, a shifted plane."""


import numpy as np
import pytest
import trimesh

from ltcli.errors import LtraceError
from ltcli.io import meshes
from ltcli.metrics.mesh import mesh_metrics
from ltcli.paths import data_root

DATA = data_root()


def _sphere(r: float) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=r)   # 5,120 faces, sagitta ~ 1e-3 r


def test_concentric_spheres_chamfer_is_radius_gap():
    r, d = 0.5, 0.01
    m = mesh_metrics(_sphere(r + d), _sphere(r), n_samples=4000)
    # Every point of one sphere is exactly d from the other sphere; faceting adds < 1e-3 r.
    assert m.chamfer_l1 == pytest.approx(d, abs=0.1 * d)
    assert m.accuracy == pytest.approx(d, abs=0.1 * d) and m.completeness == pytest.approx(d, abs=0.1 * d)
    assert m.normal_consistency > 0.999
    assert m.gt_diagonal == pytest.approx(2 * r * np.sqrt(3), rel=2e-3)   # the sphere's bbox diagonal
    assert m.chamfer_l1_pct == pytest.approx(100 * m.chamfer_l1 / m.gt_diagonal)
    # default tau = 1 % of the diagonal = 0.0173 > d: everything within
    assert m.threshold == pytest.approx(0.01 * m.gt_diagonal) and m.fscore == 1.0
    tight = mesh_metrics(_sphere(r + d), _sphere(r), n_samples=2000, threshold=0.5 * d)
    assert tight.fscore == 0.0 and tight.precision == 0.0 and tight.recall == 0.0


def test_mesh_against_itself():
    m = trimesh.creation.torus(major_radius=0.6, minor_radius=0.2, major_sections=64, minor_sections=32)
    res = mesh_metrics(m, m, n_samples=3000)
    assert res.chamfer_l1 < 1e-9 and res.fscore == 1.0
    assert res.normal_consistency == pytest.approx(1.0, abs=1e-9)


def test_plane_shift_precision_recall_and_normals():
    """A unit square vs the same square raised by h and half as large: closed-form P/R."""
    gt = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    h = 0.02
    pred = trimesh.Trimesh([[0, 0, h], [0.5, 0, h], [0.5, 1, h], [0, 1, h]], [[0, 1, 2], [0, 2, 3]])
    res = mesh_metrics(pred, gt, n_samples=20000, threshold=0.05)
    assert res.accuracy == pytest.approx(h, abs=1e-12)               # pred points sit right above gt
    assert res.precision == 1.0
    # gt samples with x > 0.5 are at distance sqrt((x-0.5)^2 + h^2); below tau when x < 0.5 + sqrt(tau^2-h^2)
    frac = 0.5 + np.sqrt(0.05 ** 2 - h ** 2)
    assert res.recall == pytest.approx(frac, abs=0.01)
    assert res.normal_consistency == pytest.approx(1.0, abs=1e-12)


def test_bad_inputs():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(LtraceError, match="empty"):
        mesh_metrics(empty, _sphere(1.0), n_samples=10)
    with pytest.raises(LtraceError, match="threshold"):
        mesh_metrics(_sphere(1.0), _sphere(1.0), n_samples=10, threshold=0.0)


@pytest.mark.data
@pytest.mark.skipif(not (DATA / "meshes" / "stanford-bunny.obj").is_file(), reason="no ../shared/data meshes")
def test_bunny_vs_offset_bunny():
    bunny = meshes.load_mesh(DATA / "meshes" / "stanford-bunny.obj")
    shifted = bunny.copy()
    t = 0.001                                                       # 1 mm on a ~0.2 m bunny
    shifted.apply_translation([t, 0, 0])
    res = mesh_metrics(shifted, bunny, n_samples=2000)
    assert 0 < res.chamfer_l1 <= t + 1e-12                          # a shift moves points by at most t
    assert res.normal_consistency > 0.9
