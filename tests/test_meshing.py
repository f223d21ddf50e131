"""Marching cubes in slabs against analytic SDFs: vertex positions, normals, orientation, grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.meshing import camera_views, extract_mesh, largest_component, save_mesh_file, turntable, vertex_colors
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF


class Sphere(SDF):
    def __init__(self, r: float, c=(0.0, 0.0, 0.0)) -> None:
        self.r, self.c = r, torch.tensor(c)

    def __call__(self, x):
        return (x - self.c.to(x.dtype)).norm(dim=-1) - self.r


class TwoSpheres(SDF):
    """A big sphere and a small one, apart (two components)."""

    def __call__(self, x):
        a = (x - torch.tensor([-0.3, 0.0, 0.0])).norm(dim=-1) - 0.4
        b = (x - torch.tensor([0.6, 0.0, 0.0])).norm(dim=-1) - 0.15
        return torch.minimum(a, b)


class Ripple(SDF):
    """z - A sin(k x): a plane with a sinusoidal bump of amplitude A (not exactly an SDF; its zero
    set is z = A sin(k x))."""

    def __init__(self, amplitude: float, wavelength: float) -> None:
        self.a, self.k = amplitude, 2 * np.pi / wavelength

    def __call__(self, x):
        return x[:, 2] - self.a * torch.sin(self.k * x[:, 0])


LO, HI = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])


@pytest.mark.parametrize("slab", [4, 7, 200])
def test_sphere_mesh_vertices_lie_on_the_sphere_and_slabs_join_watertight(slab):
    m = extract_mesh(Sphere(0.5, (0.1, -0.05, 0.02)), 48, LO, HI, slab=slab)
    r = np.linalg.norm(m.vertices - [0.1, -0.05, 0.02], axis=1)
    assert np.abs(r - 0.5).max() < 2.5e-3                     # voxel 0.0426: MC error << voxel
    assert m.is_watertight                                     # slabs merged without cracks
    assert m.volume == pytest.approx(4 / 3 * np.pi * 0.125, rel=0.01)   # positive: outward faces
    n_true = (m.vertices - [0.1, -0.05, 0.02]) / r[:, None]
    assert np.abs((m.vertex_normals * n_true).sum(1) - 1).max() < 1e-5


def test_slab_count_does_not_change_the_mesh():
    a = extract_mesh(Sphere(0.5), 33, LO, HI, slab=5)
    b = extract_mesh(Sphere(0.5), 33, LO, HI, slab=64)
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    assert np.allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0), atol=1e-9)


def test_sdf_grid_output_is_a_gridsdf_of_the_same_function():
    res = 33
    grid = np.zeros((res, res, res), np.float32)
    extract_mesh(Sphere(0.5, (0.2, 0.0, -0.1)), res, LO, HI, slab=6, grid_out=grid)
    g = GridSDF(grid, bound=1.0)
    x = torch.rand(500, 3, generator=torch.Generator().manual_seed(0)) * 1.6 - 0.8
    assert torch.allclose(g(x), Sphere(0.5, (0.2, 0.0, -0.1))(x), atol=0.01)
    assert np.allclose(grid, GridSDF.from_function(Sphere(0.5, (0.2, 0.0, -0.1)), res=res).values.numpy(), atol=1e-6)


def test_smoothed_slabs_equal_filtering_the_whole_grid():
    from scipy.ndimage import gaussian_filter

    lo, hi, res, sigma = np.array([-1.0, -0.8, -0.5]), np.array([1.0, 0.9, 0.6]), 41, 0.06
    grid = np.zeros((res, res, res), np.float32)
    m = extract_mesh(Sphere(0.45, (0.1, 0.0, 0.05)), res, lo, hi, slab=5, grid_out=grid, smooth=sigma)
    raw = np.zeros_like(grid)
    extract_mesh(Sphere(0.45, (0.1, 0.0, 0.05)), res, lo, hi, slab=64, grid_out=raw)
    vox = sigma * (res - 1) / (hi - lo)                                 # per-axis sigma in voxels (x, y, z)
    whole = gaussian_filter(raw, tuple(vox[::-1]), mode="nearest")     # grid is [z, y, x]
    assert np.abs(grid - whole).max() < 1e-6
    assert m.is_watertight and m.volume > 0                            # outward faces, mesh normals
    assert (m.vertex_normals * (m.vertices - [0.1, 0.0, 0.05])).sum(1).min() > 0


def test_smoothing_attenuates_a_ripple_by_the_gaussian_transfer_function():
    amp, wavelength, sigma = 0.02, 0.25, 0.04                          # 8 voxels per wavelength at 65^3
    k = 2 * np.pi / wavelength
    for s, gain in [(0.0, 1.0), (sigma, np.exp(-0.5 * (k * sigma) ** 2))]:   # continuous transfer: 0.60
        m = extract_mesh(Ripple(amp, wavelength), 65, LO, HI, smooth=s)
        v = m.vertices[(np.abs(m.vertices[:, :2]) < 0.7).all(1)]        # away from the box faces
        basis = np.stack([np.sin(k * v[:, 0]), np.cos(k * v[:, 0]), np.ones(len(v))], 1)
        a, b, _ = np.linalg.lstsq(basis, v[:, 2], rcond=None)[0]
        assert np.hypot(a, b) == pytest.approx(amp * gain, rel=0.03)


def test_largest_component_keeps_the_big_sphere_with_its_normals():
    m_all = extract_mesh(TwoSpheres(), 64, LO, HI)
    m = largest_component(m_all)
    assert len(m_all.split(only_watertight=False)) == 2
    assert np.linalg.norm(m.vertices - [-0.3, 0, 0], axis=1).max() < 0.41
    assert len(m.faces) > len(m_all.faces) / 2
    outward = (m.vertices - [-0.3, 0, 0]) / np.linalg.norm(m.vertices - [-0.3, 0, 0], axis=1, keepdims=True)
    assert (m.vertex_normals * outward).sum(1).min() > 0.95


def test_empty_level_set_is_a_one_line_error():
    with pytest.raises(LtraceError, match="no zero crossing"):
        extract_mesh(Sphere(3.0), 16, LO, HI)


def test_vertex_colors_turntable_and_export(tmp_path):
    m = extract_mesh(Sphere(0.5), 32, LO, HI)
    cols = vertex_colors(m, lambda x, d: torch.stack([(x[:, 0] > 0).float(), torch.zeros(len(x)), -d[:, 2] * 0 + 0.5], 1))
    assert cols.shape == (len(m.vertices), 4)
    assert set(np.unique(cols[:, 0])) == {0, 255} and np.all(cols[:, 1] == 0)
    m.visual.vertex_colors = cols
    img = turntable(m, n_views=3, size=48)
    assert img.shape == (48, 144, 3)
    assert img[0, 0].tolist() == [1.0, 1.0, 1.0] and img[24, 24].max() < 1.0   # background / object
    for fmt in ("ply", "obj", "glb"):
        save_mesh_file(tmp_path / f"m.{fmt}", m)
        back = trimesh.load(tmp_path / f"m.{fmt}", force="mesh")
        assert len(back.faces) == len(m.faces)
    with pytest.raises(LtraceError, match="ply, obj or glb"):
        save_mesh_file(tmp_path / "m.stl", m)


@pytest.mark.parametrize("up, tall", [((0.0, -1.0, 0.0), True), ((0.0, 0.0, 1.0), False)])
def test_turntable_orbits_the_given_up_axis(up, tall):
    post = trimesh.creation.box(extents=(0.2, 1.6, 0.2))                   # a post along the y axis
    img = turntable(post, n_views=2, size=64, up=up)
    for view in np.split(img, 2, axis=1):
        rows, cols = np.nonzero((view < 0.99).any(-1))
        h, w = rows.max() - rows.min(), cols.max() - cols.min()
        assert (h > 2 * w) if tall else (w > 2 * h)


def test_camera_views_match_the_exact_silhouette_and_show_the_photo():
    import neus_sphere_scene as scene

    from ltcli.io.images import linear_to_srgb

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=scene.RADIUS)       # the scene's sphere, faceted
    sphere.visual.vertex_colors = np.tile([255, 0, 0, 255], (len(sphere.vertices), 1)).astype(np.uint8)
    cams = scene.cameras(2, 40)
    cams[1] = cams[1].scaled(0.5)                                                      # rows of two sizes
    photos = [scene.render(c)[0] for c in cams]
    img = camera_views(sphere, cams, photos)
    assert img.shape == (40 + 20, 3 * 40, 3)
    for k, (cam, top) in enumerate(zip(cams, (0, 40))):
        h, w = cam.height, cam.width
        grey, tint, photo = (img[top:top + h, i * w:(i + 1) * w] for i in range(3))
        hit = (grey < 0.999).any(-1)
        exact = scene.render(cam)[1] > 0.5
        assert (hit & exact).sum() / (hit | exact).sum() > 0.97                      # IoU with the exact sphere
        assert np.allclose(grey[hit], grey[hit][:, :1]) and np.all(tint[hit][:, 1] == 0)   # grey; red
        np.testing.assert_allclose(photo, linear_to_srgb(photos[k]), atol=1e-6)
        assert np.all(img[top:top + h, 3 * w:] == 1.0)                                # padding of the narrow row
    with pytest.raises(LtraceError, match="photo 40x40 for a 20x20 camera"):
        camera_views(sphere, cams[1:], photos[:1])
    with pytest.raises(LtraceError, match="at least one camera"):
        camera_views(sphere, [], [])


def test_camera_views_put_an_off_centre_ball_where_the_camera_projects_it():
    import neus_sphere_scene as scene

    centre = np.array([0.3, -0.2, 0.25])                                 # right of and above the aim point
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    ball.apply_translation(centre)
    for cam in scene.cameras(3, 64):
        img = camera_views(ball, [cam], [np.zeros((64, 64, 3), np.float32)])[:, :64]
        rows, cols = np.nonzero((img < 0.999).any(-1))
        uv, _ = cam.project(centre[None])
        np.testing.assert_allclose([cols.mean() + 0.5, rows.mean() + 0.5], uv[0], atol=0.5)   # pixel centres


def test_cameras_up_is_the_axis_level_cameras_share():
    from ltcli.cameras import cameras_up
    from ltcli.synth.views import train_views
    from neus_sphere_scene import look_at_c2w

    z = np.array([0.0, 0.0, 1.0])
    cams = [Camera.from_dict(v.camera_dict()) for v in train_views(40, 16, seed=0)]   # upper hemisphere, +Z up
    np.testing.assert_allclose(cameras_up(cams), z, atol=1e-9)

    def cap(rolls):                                   # DTU-like: one side only, looking down at 20-50 deg
        out = []
        for k, roll in enumerate(rolls):
            az, el = np.radians(-60 + 120 * k / (len(rolls) - 1)), np.radians(20 + 30 * (k % 3) / 2)
            c2w = look_at_c2w(3 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
            c, s = np.cos(roll), np.sin(roll)
            c2w[:3, :3] = c2w[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])   # about the view axis
            out.append(Camera(8, 8, 8.0, 8.0, 4.0, 4.0, c2w, None))
        return out

    level = cap(np.zeros(13))
    mean_up = -np.mean([c.c2w[:3, 1] for c in level], axis=0)
    assert np.degrees(np.arccos(mean_up @ z / np.linalg.norm(mean_up))) > 10   # the mean leans back
    np.testing.assert_allclose(cameras_up(level), z, atol=1e-9)
    rolled = cap(np.radians(np.random.default_rng(0).uniform(-40, 40, 13)))  # x axes no longer level
    mean_up = -np.mean([c.c2w[:3, 1] for c in rolled], axis=0)
    np.testing.assert_allclose(cameras_up(rolled), mean_up / np.linalg.norm(mean_up), atol=1e-12)
    c2w = np.eye(4)                                                        # OpenCV y down = +Y: up is -Y
    flat = Camera(8, 8, 8.0, 8.0, 4.0, 4.0, c2w, None)
    assert np.allclose(cameras_up([flat]), [0.0, -1.0, 0.0])
