"""Camera-ray surface finding, Embree mesh visibility and volume integration vs analytic truths."""

import math

import numpy as np
import torch
import trimesh

from ltcli.lights import LightGrid
from ltcli.sdf.analytic import Plane, Sphere, Union
from ltcli.tracing.camera import trace_surface
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.mesh import MeshCaster, mesh_visibility
from ltcli.tracing.params import LTraceParams
from ltcli.tracing.volume import VolumeParams, volume_visibility

RNG = np.random.default_rng(3)


def _rays(n, spread=0.15):
    o = np.tile([[0.0, 0.0, 3.0]], (n, 1))
    d = RNG.normal(size=(n, 3)) * spread + [0, 0, -1]
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_camera_rays_hit_a_sphere_where_the_quadratic_says():
    o, d = _rays(4000)
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - 0.25)
    t_true = -b - np.sqrt(np.maximum(disc, 0))
    for sdf, tol in ((Sphere(radius=0.5), 1e-6), (Sphere(radius=0.5).to_grid(96, 1.0), 2e-3)):
        hit, t, p, n = trace_surface(sdf, o, d)
        clear = np.abs(disc) > 0.01  # away from the silhouette
        assert (hit[clear] == (disc[clear] > 0)).all()
        sel = clear & hit
        assert np.percentile(np.abs(t[sel] - t_true[sel]), 99) < tol  # grid: trilinear error
        cosn = (n[sel] * p[sel] / np.linalg.norm(p[sel], axis=1, keepdims=True)).sum(1)
        assert cosn.min() > 0.999
        assert np.isfinite(t[hit]).all() and np.isinf(t[~hit]).all()


def test_embree_first_hit_and_occlusion():
    caster = MeshCaster(trimesh.creation.icosphere(5, radius=0.5))
    o, d = _rays(2000)
    hit, t, face = caster.first_hit(o, d)
    b = (o * d).sum(1)
    disc = b * b - ((o * o).sum(1) - 0.25)
    clear = np.abs(disc) > 0.01
    assert (hit[clear] == (disc[clear] > 0)).all()
    # a floor point under a sphere: straight up occluded, sideways free
    scene = trimesh.util.concatenate([trimesh.creation.icosphere(4, radius=0.2).apply_translation((0, 0, 0.5)),
                                      trimesh.creation.box(extents=(1.5, 1.5, 0.1)).apply_translation((0, 0, -0.05))])
    c2 = MeshCaster(scene)
    x = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    w = np.array([[0, 0, 1], [1, 0, 1], [0, 0, -1]], np.float32)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    r = mesh_visibility(c2, x, n, w)
    assert r.vis[0].tolist() == [0, 1, 0] and r.status[0, 2] == 0


def test_volume_integration_agrees_with_analytic_shadowing():
    """Floor + a sphere (r=0.2) at height 0.5: the shadow cone from the origin has half-angle
    asin(0.2 / 0.5); volume integration is ~0 inside, ~1 well outside."""
    scene = Union(Plane(), Sphere((0, 0, 0.5), 0.2))
    x = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    dirs = LightGrid(16, 32).directions
    ang = np.degrees(np.arccos(np.clip(dirs[:, 2], -1, 1)))
    half = math.degrees(math.asin(0.4))
    v = volume_visibility(scene, x, n, dirs, VolumeParams())[0]
    inside, outside = ang < half - 3, (ang > half + 3) & (dirs[:, 2] > 0.05)
    assert inside.sum() > 5 and outside.sum() > 50
    assert v[inside].max() < 0.05 and v[outside].min() > 0.95
    assert (v[dirs[:, 2] <= 0] == 0).all() and np.isfinite(v).all()
    lt = trace_visibility(scene, x, n, dirs, LTraceParams(), backend="torch").vis[0]
    assert (lt[inside] == 0).all() and (lt[outside] == 1).all()
