"""Mesh metrics against closed forms: concentric spheres, a cube in a larger cube, a mesh against
itself, a shifted plane; closest points against trimesh's exhaustive search; standard errors
against the spread over seeds."""


import numpy as np
import pytest
import trimesh

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.io import meshes
from scipy.integrate import dblquad

from ltcli.metrics.mesh import SurfaceIndex, mesh_metrics, region_shares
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


def test_cube_in_a_larger_cube_closed_form():
    """GT cube of half-size a, pred cube of half-size b = a + e, both centred. Completeness = e
    exactly (the parallel face is closest). A pred point (b, y, z) is at sqrt(e^2 + u^2 + v^2)
    from the GT cube, u = max(|y| - a, 0), v = max(|z| - a, 0): face centre, edge strips, corners."""
    a, e = 0.5, 0.1
    b = a + e
    gt, pred = trimesh.creation.box(extents=(2 * a,) * 3), trimesh.creation.box(extents=(2 * b,) * 3)
    w_face, w_strip, w_corner = (a / b) ** 2, 2 * (a / b) * (e / b), (e / b) ** 2
    strip = e / 2 * (np.sqrt(2) + np.arcsinh(1.0))                       # mean of sqrt(e^2+u^2), u in [0,e]
    corner = e * dblquad(lambda u, v: np.sqrt(1 + u * u + v * v), 0, 1, 0, 1)[0]
    acc = w_face * e + w_strip * strip + w_corner * corner
    tau = 1.2 * e                                                        # below tau: u < e sqrt(0.44)
    prec = w_face + w_strip * np.sqrt(0.44) + w_corner * np.pi * 0.44 / 4
    m = mesh_metrics(pred, gt, n_samples=40000, threshold=tau)
    assert m.completeness == pytest.approx(e, abs=1e-9)
    assert m.accuracy == pytest.approx(acc, abs=4 * m.chamfer_l1_se * 2)
    assert m.chamfer_l1 == pytest.approx(0.5 * (acc + e), abs=4 * m.chamfer_l1_se)
    assert m.recall == 1.0 and m.precision == pytest.approx(prec, abs=4 * np.sqrt(prec * (1 - prec) / 40000))
    assert m.fscore == pytest.approx(2 * prec / (1 + prec), abs=4 * m.fscore_se)


def test_closest_points_match_exhaustive_search():
    """Query points near and far from a bumpy sphere (inside, outside, at the centre): the
    k-d tree candidates give trimesh's exhaustive closest-point distances."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    v = m.vertices
    m.vertices = v * (1 + 0.05 * np.sin(9 * v[:, :1]) * np.cos(7 * v[:, 1:2]))
    q = np.random.default_rng(3).uniform(-0.8, 0.8, (400, 3))
    d, face = SurfaceIndex(m, n_index=20000).query(q)
    _, d_exact, _ = trimesh.proximity.closest_point(m, q)
    assert np.abs(d - d_exact).max() < 1e-6
    tri = m.triangles[face]
    closest = trimesh.triangles.closest_point(tri, q)
    assert np.allclose(np.linalg.norm(closest - q, axis=1), d)          # the face returned holds it


def test_standard_errors_match_the_spread_over_seeds():
    gt, pred = trimesh.creation.box(extents=(1.0,) * 3), trimesh.creation.box(extents=(1.1, 1.2, 1.3))
    runs = [mesh_metrics(pred, gt, n_samples=1500, seed=s, threshold=0.08, index_samples=20000) for s in range(16)]
    for key in ("chamfer_l1", "fscore", "normal_consistency"):
        spread = np.std([getattr(r, key) for r in runs], ddof=1)
        se = np.mean([getattr(r, key + "_se") for r in runs])
        assert 0.5 < spread / se < 2.0, (key, spread, se)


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


def test_degenerate_faces_do_not_break_the_metrics():
    """Marching cubes can emit zero-area faces (repeated or collinear corners): the exact
    point-triangle kernel must return finite distances, and such faces (no area: never
    sampled, and a degenerate face's points lie on its neighbours) change no metric."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v, f = sphere.vertices, sphere.faces
    a, b = f[0, 0], f[0, 1]
    mid = len(v)
    bad = np.vstack([v, 0.5 * (v[a] + v[b])])                       # a point on an existing edge
    faces = np.vstack([f, [[a, a, b], [a, mid, b], [b, b, b]]])     # zero-length edge, collinear, point
    degenerate = trimesh.Trimesh(bad, faces, process=False)
    ref = mesh_metrics(sphere, trimesh.creation.icosphere(subdivisions=4, radius=1.02))
    got = mesh_metrics(degenerate, trimesh.creation.icosphere(subdivisions=4, radius=1.02))
    assert np.isfinite(got.chamfer_l1)
    assert got.chamfer_l1 == pytest.approx(ref.chamfer_l1, rel=1e-6)
    assert got.normal_consistency == pytest.approx(ref.normal_consistency, rel=1e-6)


def _top_down_camera(height: float, half_fov_tan: float, size: int = 64) -> Camera:
    """An OpenCV camera at (0, 0, height) looking down -Z (x right = +X, y down = -Y)."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]).T
    c2w[2, 3] = height
    f = 0.5 * size / half_fov_tan
    return Camera(size, size, f, f, 0.5 * size, 0.5 * size, c2w, None)


def _slab(depth: float) -> trimesh.Trimesh:
    """The box [-1, 1]^2 x [-depth, 0]: its top face is the only one a camera above sees."""
    return trimesh.creation.box(extents=(2.0, 2.0, depth)).apply_translation((0.0, 0.0, -0.5 * depth))


def test_observed_surface_ignores_what_no_camera_sees():
    # Two slabs with the same top face, one much deeper: a camera straight above sees only the
    # top faces (the sides are hidden behind the top's edges), so on the observed surface they
    # agree exactly, while over the whole meshes the bottoms 0.3 apart count.
    gt, pred = _slab(0.2), _slab(0.5)
    cams = [_top_down_camera(5.0, 0.25)]
    whole = mesh_metrics(pred, gt, n_samples=20000)
    seen = mesh_metrics(pred, gt, n_samples=20000, cameras=cams)
    assert whole.chamfer_l1 > 0.05 and whole.observed_fraction_pred is None
    assert seen.chamfer_l1 < 1e-6 and seen.normal_consistency > 0.999 and seen.fscore == 1.0
    # kept fractions = top area / total area: 4 / 9.6 (GT) and 4 / 12 (pred)
    assert seen.observed_fraction_gt == pytest.approx(4.0 / 9.6, abs=0.015)
    assert seen.observed_fraction_pred == pytest.approx(4.0 / 12.0, abs=0.015)


def test_observed_surface_stops_at_the_image_border():
    # A narrow camera sees the top face only where |x|, |y| < 5 * 0.1 = 0.5: a quarter of it.
    gt = _slab(0.2)
    m = mesh_metrics(gt, gt, n_samples=20000, cameras=[_top_down_camera(5.0, 0.1)])
    assert m.observed_fraction_gt == pytest.approx(1.0 / 9.6, abs=0.01)
    with pytest.raises(LtraceError, match="observe none"):
        mesh_metrics(gt, gt, n_samples=2000, cameras=[_top_down_camera(-5.0, 0.1)])   # below, looking down


def test_crop_to_observed_keeps_the_faces_a_camera_sees():
    from ltcli.metrics.observed import crop_to_observed

    slab = _slab(0.2)
    top = crop_to_observed(slab, [_top_down_camera(5.0, 0.25)])
    assert top.area == pytest.approx(4.0) and np.allclose(top.face_normals, [0.0, 0.0, 1.0])
    assert len(top.vertices) == 4                                    # unreferenced corners dropped
    with pytest.raises(ValueError, match="no face"):
        crop_to_observed(slab, [_top_down_camera(-5.0, 0.1)])


def test_crop_to_faces_enough_cameras_see():
    from ltcli.metrics.observed import crop_to_observed, observation_counts

    slab = _slab(0.2).subdivide().subdivide().subdivide().subdivide()       # top: 512 triangles of 1/16^2 x 2
    wide, narrow = _top_down_camera(5.0, 0.25), _top_down_camera(5.0, 0.1)   # narrow: |x|, |y| < 0.5
    counts = observation_counts(slab, slab.triangles_center, [wide, narrow])
    c = slab.triangles_center
    top = c[:, 2] > -1e-9
    assert (counts[~top] == 0).all()
    assert (counts[top] == np.where((np.abs(c[top, :2]) < 0.5).all(1), 2, 1)).all()
    assert crop_to_observed(slab, [wide, narrow]).area == pytest.approx(4.0)
    assert crop_to_observed(slab, [wide, narrow], min_views=2).area == pytest.approx(1.0)
    with pytest.raises(ValueError, match="3 of the cameras"):
        crop_to_observed(slab, [wide, narrow], min_views=3)


def test_region_shares_of_a_filled_blind_hole_closed_form():
    """GT: a 6 x 6 x 4 voxel block with a blind hole of width w = 2 and depth D = 2 in its top;
    prediction: the block with the hole filled (a lid). Outside the hole the two surfaces
    coincide, so the hole's box holds all of the Chamfer and the NC deficit. GT side: the floor
    is D from the lid, a wall point at depth z is z from it (sum w^2 D + 2 w D^2); lid side: a
    lid point's closest GT point is on the nearest wall (mean w / 6 over the square, below D).
    Walls and lid are perpendicular: |cos| 0 for the wall samples, 1 on the floor."""
    from ltcli.synth.geometry import voxel_surface

    occ = np.ones((6, 6, 4), bool)
    gt_occ = occ.copy()
    gt_occ[2:4, 2:4, 2:4] = False
    meshes_ = []
    for o in (occ, gt_occ):
        v, f, _ = voxel_surface(o, np.zeros(o.shape, np.int64), 1.0, np.zeros(3))
        meshes_.append(trimesh.Trimesh(v, f, process=False))
    pred, gt = meshes_
    w = d = 2.0
    hole = [(np.array([2.0, 2.0, 2.0]) - 1e-6, np.array([4.0, 4.0, 4.0]) + 1e-6)]
    rest = [(np.full(3, -1.0), np.array([7.0, 7.0, 1.99]))]       # everything below the hole's floor
    n, k = 50_000, 20_000                     # samples per mesh (~5k in the hole: rel. error ~1.5 %), index
    shares = region_shares(pred, gt, {"hole": hole, "below": rest}, n_samples=n, index_samples=k)
    whole = mesh_metrics(pred, gt, n_samples=n, index_samples=k)
    diag = float(np.linalg.norm(gt.extents))
    h = shares["hole"]
    assert h["gt_share"] == pytest.approx((w * w + 4 * w * d) / gt.area, rel=0.06)
    assert h["pred_share"] == pytest.approx(w * w / pred.area, rel=0.06)
    gt_part, pred_part = (w * w * d + 2 * w * d * d) / gt.area, (w * w * w / 6) / pred.area
    assert h["chamfer_l1_pct"] == pytest.approx(100 * 0.5 * (gt_part + pred_part) / diag, rel=0.06)
    # the walls' samples pay 1 each; a lid sample's closest GT point is on the rim, shared by a wall
    # (pays 1) and the top face (pays 0), so its share lies between none and all of the lid's
    walls, lid = 0.5 * 4 * w * d / gt.area, 0.5 * w * w / pred.area
    assert walls * 0.94 < h["nc_deficit"] < (walls + lid) * 1.06
    assert h["chamfer_l1_pct"] == pytest.approx(whole.chamfer_l1_pct, rel=1e-9)
    assert h["nc_deficit"] == pytest.approx(1 - whole.normal_consistency, rel=1e-9)
    assert shares["below"]["chamfer_l1_pct"] == pytest.approx(0, abs=1e-12)
    assert shares["below"]["nc_deficit"] == pytest.approx(0, abs=1e-12)
    assert shares["below"]["gt_share"] > 0.3
