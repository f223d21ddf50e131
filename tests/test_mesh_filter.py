"""The bilateral mesh filter (``ltcli.mesh_filter``) against analytic shapes: a unit cube and a
sphere, triangulated exactly and then displaced by seeded Gaussian noise of a fifth of their
mean edge length."""

import numpy as np
import pytest
import trimesh

from ltcli.errors import LtraceError
from ltcli.mesh_filter import BilateralFilter, bilateral_filter

NOISE = 0.2          # vertex noise, per axis, in mean edge lengths


def _box_distance(p: np.ndarray, half: float = 0.5) -> np.ndarray:
    """|signed distance| (N,) from points (N, 3) to the surface of the cube [-half, half]^3."""
    q = np.abs(p) - half
    return np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))


def _cube_normals(points: np.ndarray) -> np.ndarray:
    """(N, 3) outward normals of the cube face nearest each point (the axis of its largest |coordinate|)."""
    k = np.argmax(np.abs(points), axis=1)
    n = np.zeros_like(points)
    n[np.arange(len(points)), k] = np.sign(points[np.arange(len(points)), k])
    return n


def _noisy(mesh: trimesh.Trimesh, seed: int = 0) -> tuple[trimesh.Trimesh, float]:
    edge = float(mesh.edges_unique_length.mean())
    rng = np.random.default_rng(seed)
    moved = np.asarray(mesh.vertices) + rng.normal(0.0, NOISE * edge, mesh.vertices.shape)
    return trimesh.Trimesh(moved, mesh.faces, process=False), edge


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    m = trimesh.creation.box((1.0, 1.0, 1.0))
    for _ in range(5):
        m = m.subdivide()                       # 12,288 faces, all on the cube's faces
    return m


def test_a_noisy_cube_comes_back_flat_with_its_edges_sharp(cube):
    noisy, edge = _noisy(cube)
    out = bilateral_filter(noisy)
    on_edge = np.isclose(np.abs(np.asarray(cube.vertices)), 0.5).sum(axis=1) >= 2
    before, after = _box_distance(np.asarray(noisy.vertices)), _box_distance(np.asarray(out.vertices))
    rounded = _box_distance(np.asarray(trimesh.smoothing.filter_taubin(noisy.copy(), iterations=25).vertices))
    assert after.mean() < 0.3 * before.mean()                 # measured 0.030 against 0.160 edges
    assert after[on_edge].mean() < 0.1 * edge                 # 0.050 edges: the crease stays
    assert rounded[on_edge].mean() > 2 * after[on_edge].mean()  # where Taubin smoothing rounds it (0.24)
    cos = np.abs((out.face_normals * _cube_normals(out.triangles_center)).sum(axis=1))
    cos_noisy = np.abs((noisy.face_normals * _cube_normals(noisy.triangles_center)).sum(axis=1))
    assert cos.mean() > 0.985 > cos_noisy.mean()              # 0.990 against 0.883


def test_a_clean_cube_is_left_in_place(cube):
    out = bilateral_filter(cube)
    assert np.abs(np.asarray(out.vertices) - np.asarray(cube.vertices)).max() < 1e-4
    np.testing.assert_array_equal(out.faces, cube.faces)


def test_a_noisy_sphere_comes_back_round_without_shrinking():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    noisy, edge = _noisy(sphere, seed=1)
    r_before = np.linalg.norm(noisy.vertices, axis=1) - 0.5
    r_after = np.linalg.norm(bilateral_filter(noisy).vertices, axis=1) - 0.5
    assert np.sqrt(np.mean(r_after ** 2)) < 0.25 * np.sqrt(np.mean(r_before ** 2))   # 0.033 against 0.20 edges
    assert abs(r_after.mean() - r_before.mean()) < 0.01 * edge


def test_no_passes_return_the_mesh_unchanged(cube):
    noisy, _ = _noisy(cube)
    out = bilateral_filter(noisy, BilateralFilter(normal_passes=0))
    np.testing.assert_array_equal(out.vertices, noisy.vertices)


@pytest.mark.parametrize("kwargs", [{"normal_passes": -1}, {"normal_passes": 1.5}, {"vertex_passes": True},
                                    {"normal_sigma": 0.0}, {"normal_sigma": "wide"}, {"max_turn_deg": 0},
                                    {"max_turn_deg": 181.0}])
def test_bad_parameters_are_refused(kwargs):
    with pytest.raises(LtraceError, match="bilateral filter"):
        BilateralFilter(**kwargs)


def _turned_against_neighbours(mesh: trimesh.Trimesh) -> int:
    """How many faces point against the sum of the normals of the faces sharing their edges."""
    fn, adj = mesh.face_normals, mesh.face_adjacency
    around = np.zeros_like(fn)
    np.add.at(around, adj[:, 0], fn[adj[:, 1]])
    np.add.at(around, adj[:, 1], fn[adj[:, 0]])
    return int(((fn * around).sum(axis=1) < 0).sum())


def test_the_vertex_update_does_not_fold_marching_cubes_slivers_over():
    """Marching cubes of a cube's exact SDF plus seeded node noise of a fifth of a voxel: its
    slivers fold over under the unguarded vertex update (9 faces measured), and not with the guard."""
    from skimage.measure import marching_cubes

    t = np.linspace(-1.0, 1.0, 48)
    grid = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
    values = _box_distance(grid, 0.55) * np.where(np.all(np.abs(grid) < 0.55, axis=1), -1.0, 1.0)
    values = values.reshape(48, 48, 48) + 0.2 * (t[1] - t[0]) * np.random.default_rng(0).standard_normal((48,) * 3)
    v, f, _, _ = marching_cubes(values, 0.0, spacing=(t[1] - t[0],) * 3)
    mesh = trimesh.Trimesh(v, f, process=True)
    assert _turned_against_neighbours(mesh) == 0
    assert _turned_against_neighbours(bilateral_filter(mesh, BilateralFilter(max_turn_deg=180.0))) > 0
    assert _turned_against_neighbours(bilateral_filter(mesh)) == 0
