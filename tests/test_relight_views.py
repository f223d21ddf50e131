"""The per-view relight pipeline on analytic scenes: hits, L-Tracing visibility, shading."""

import numpy as np
import pytest
import trimesh

from ltcli.cameras import Camera
from ltcli.lights import LightGrid
from ltcli.relight.probe import olat_light
from ltcli.relight.views import (constant_material, ltrace_visibility, mesh_visibility_fn, render_view, view_hits,
                                 volume_visibility_fn)
from ltcli.sdf.analytic import Box, Sphere, Union
from ltcli.tracing.params import LTraceParams
from ltcli.tracing.volume import VolumeParams


def _camera(eye, res=40, fov_deg=40.0) -> Camera:
    eye = np.asarray(eye, float)
    f = -eye / np.linalg.norm(eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = r, np.cross(f, r), f, eye
    foc = 0.5 * res / np.tan(np.radians(fov_deg) / 2)
    return Camera(width=res, height=res, fx=foc, fy=foc, cx=res / 2, cy=res / 2, c2w=c2w)


def test_sphere_hits_lie_on_the_surface_with_outward_normals():
    sdf = Sphere(radius=0.5)
    hits = view_hits(sdf, _camera([2.5, 0.0, 0.5]))
    r = np.linalg.norm(hits.points, axis=1)
    np.testing.assert_allclose(r, 0.5, atol=2e-4)
    np.testing.assert_allclose(hits.normals, hits.points / r[:, None], atol=1e-3)
    assert (np.sum(hits.normals * hits.view_dirs, axis=1) > -1e-3).all()    # seen from outside
    # the silhouette: a sphere of radius 0.5 at distance ~2.55 covers pi*tan(asin(0.5/2.55))^2 / tan(20deg)^2 / 4
    cover = hits.mask.mean()
    expect = np.pi * np.tan(np.arcsin(0.5 / np.linalg.norm([2.5, 0, 0.5]))) ** 2 / (4 * np.tan(np.radians(20)) ** 2)
    assert cover == pytest.approx(expect, rel=0.08)


def test_lambertian_sphere_with_ltracing_under_constant_light_renders_rho_L():
    # Convex object: L-Tracing must find every front-lit texel visible, so each hit renders
    # rho/pi * L * sum(cos dOmega) = rho * L (up to the 16x32 quadrature, 0.5 %).
    sdf = Sphere(radius=0.5)
    grid = LightGrid(16, 32)
    L = np.array([1.5, 1.0, 0.5], np.float32)
    rho = [0.6, 0.3, 0.8]
    hits = view_hits(sdf, _camera([2.5, 0.0, 0.5], res=24))
    bg = np.array([1.0, 1.0, 1.0])
    out = render_view(hits, constant_material(rho), [np.broadcast_to(L, (grid.n, 3))], grid,
                      ltrace_visibility(sdf, LTraceParams()), bg)
    img = out.images[0]
    ratio = img[out.mask] / (np.asarray(rho) * L)
    assert np.median(np.abs(ratio - 1)) < 6e-3 and np.quantile(np.abs(ratio - 1), 0.98) < 0.02
    np.testing.assert_array_equal(img[~out.mask], np.broadcast_to(bg, img[~out.mask].shape))
    np.testing.assert_allclose(out.albedo[out.mask], np.broadcast_to(rho, (out.mask.sum(), 3)), rtol=1e-6)
    assert np.quantile(out.mean_visibility[out.mask], 0.02) > 0.95


def _scene_mesh():
    floor = trimesh.creation.box(extents=(1.4, 1.4, 0.1))
    floor.apply_translation((0.0, 0.0, -0.05))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.25)
    ball.apply_translation((0.0, 0.0, 0.35))
    return trimesh.util.concatenate([floor, ball])


def _visibility(method, sdf):
    if method == "ltrace":
        return ltrace_visibility(sdf.to_grid(96), LTraceParams())          # the Numba path
    if method == "volume":
        return volume_visibility_fn(sdf, VolumeParams())
    return mesh_visibility_fn(_scene_mesh())


@pytest.mark.parametrize("method, tol", [("ltrace", 1e-5), ("mesh", 1e-5), ("volume", 0.05)])
def test_sphere_over_floor_casts_its_shadow_under_a_zenith_olat(method, tol):
    # A sphere above a floor slab, lit by one texel near the zenith: the floor right below the
    # sphere is in shadow (black), floor far from it renders rho/pi * I * cos * dOmega. Volume
    # integration gives a continuous V (NeuS weights at s = 100), hence its tolerance.
    floor = Box(center=(0.0, 0.0, -0.05), half=(0.7, 0.7, 0.05))
    sdf = Union(floor, Sphere(center=(0.0, 0.0, 0.35), radius=0.25))
    grid = LightGrid(8, 16)
    k = 0 * grid.w + 3                                        # top row: 11 deg from +Z
    light = olat_light(grid, k, 10.0)
    hits = view_hits(sdf, _camera([1.6, 0.4, 1.4], res=32, fov_deg=45.0))
    out = render_view(hits, constant_material([0.5, 0.5, 0.5]), [light], grid, _visibility(method, sdf),
                      np.zeros(3), chunk=300, reference=mesh_visibility_fn(_scene_mesh()))
    c = out.vis_counts
    assert c["pairs"] == int(((hits.normals @ grid.directions.T) > 0).sum())
    assert c["agree"] + c["false_shadow"] + c["false_light"] == c["pairs"]
    assert c["agree"] / c["pairs"] > (1.0 if method == "mesh" else 0.97) - 1e-12
    img = out.images[0][..., 0].ravel()[hits.pixel]
    on_floor = (np.abs(hits.points[:, 2]) < 1e-3) & (hits.normals[:, 2] > 0.99)     # top face only
    rxy = np.linalg.norm(hits.points[:, :2], axis=1)
    lit = 0.5 / np.pi * 10.0 * grid.directions[k, 2] * grid.solid_angles[k]
    under = on_floor & (rxy < 0.12)
    far = on_floor & (rxy > 0.42)
    assert under.sum() > 3 and far.sum() > 30
    assert np.all(img[under] <= tol * lit)
    np.testing.assert_allclose(img[far], lit, rtol=tol)


def test_reference_visibility_tolerates_points_slightly_inside_the_mesh():
    # Hits pushed 5e-3 inside the reference mesh: rays leaving x hit its own surface (all dark),
    # rays cast toward x from outside with a tolerance give the visibility of the true points.
    from ltcli.relight.views import mesh_reference_visibility

    mesh = _scene_mesh()
    sdf = Union(Box(center=(0.0, 0.0, -0.05), half=(0.7, 0.7, 0.05)), Sphere(center=(0.0, 0.0, 0.35), radius=0.25))
    hits = view_hits(sdf, _camera([1.6, 0.4, 1.4], res=24, fov_deg=45.0))
    dirs = LightGrid(8, 16).directions.astype(np.float32)
    exact = mesh_visibility_fn(mesh)(hits.points, hits.normals, dirs)
    inside = hits.points - 5e-3 * hits.normals
    naive = mesh_visibility_fn(mesh)(inside, hits.normals, dirs)
    tolerant = mesh_reference_visibility(mesh)(inside, hits.normals, dirs)
    front = (hits.normals @ dirs.T) > 0
    assert (naive[front] == exact[front]).mean() < 0.6
    assert (tolerant[front] == exact[front]).mean() > 0.99
