"""Built-in scene geometry, cameras, probes and the variant choice (no rendering except the
variant probe, which runs in a child process)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ltcli import lights
from ltcli.cameras import focal_from_fov, from_opengl_c2w
from ltcli.synth import scenes, sky, views
from ltcli.synth.geometry import ALBEDO_MAX, ALBEDO_MIN, voxel_surface


@pytest.fixture(scope="module", params=list(scenes.BUILTIN))
def scene(request):
    return request.param, scenes.builtin(request.param)


def test_scene_is_closed_and_inside_the_unit_sphere(scene):
    name, parts = scene
    mesh = scenes.gt_mesh(parts)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.linalg.norm(mesh.vertices, axis=1).max() < 0.95
    if name != "blocks":  # blocks: parts are regions of one closed voxel surface
        meshes = [trimesh.Trimesh(p.vertices, p.faces) for p in parts]
        assert all(m.is_watertight and m.volume > 0 for m in meshes)
        for i, a in enumerate(meshes):
            for j, b in enumerate(meshes):
                if i != j:
                    assert not b.contains(a.vertices).any(), f"{parts[i].name} intersects {parts[j].name}"


def test_cavity_boxes_are_empty_space_over_solid_floors(scene):
    """``cavity_boxes`` names carved space: each box's centre is outside the solid, a point half
    a voxel below its floor inside it and a ray down its axis hits the floor first."""
    name, parts = scene
    boxes = scenes.cavity_boxes(name)
    assert bool(boxes) == (name == "blocks")
    if not boxes:
        return
    mesh = scenes.gt_mesh(parts)
    for lo, hi in (b for bs in boxes.values() for b in bs):
        centre = 0.5 * (lo + hi)
        below = np.array([centre[0], centre[1], lo[2] - 0.5 * scenes.VOXEL])
        assert not mesh.contains(centre[None])[0] and mesh.contains(below[None])[0]
        hit, _, _ = mesh.ray.intersects_location([[centre[0], centre[1], hi[2] - 1e-4]], [[0.0, 0.0, -1.0]],
                                                 multiple_hits=False)
        assert hit[0, 2] == pytest.approx(lo[2], abs=1e-6)


def test_albedo_varies_within_range_and_roughness_per_part(scene):
    _, parts = scene
    for p in parts:
        assert p.albedo.shape == p.vertices.shape
        assert ALBEDO_MIN <= p.albedo.min() and p.albedo.max() <= ALBEDO_MAX
        assert p.albedo.std(axis=0).max() > 0.02, f"{p.name}: albedo is not spatially varying"
    assert len({p.roughness for p in parts}) >= 3


def test_voxel_surface_is_the_closed_boundary():
    occ = np.zeros((6, 6, 6), bool)
    occ[1:5, 1:5, 1:3] = True
    occ[2:4, 2:4, 1:3] = False     # a square hole through a slab
    occ[1:3, 1:3, 3:5] = True      # a block on top
    v, f, labels = voxel_surface(occ, np.arange(occ.size).reshape(occ.shape) % 3, 0.1, np.array([1.0, 2.0, 3.0]))
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(occ.sum() * 1e-3)            # outward: positive volume
    assert m.euler_number == 0                                    # one through-hole: genus 1
    assert len(labels) == len(f)
    assert np.allclose(v.min(0), [1.1, 2.1, 3.1])


def test_cameras_look_at_the_origin_with_z_up():
    vs = views.train_views(50, 64, seed=3)
    for v in vs:
        r = v.c2w[:3, :3]
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
        eye = v.c2w[:3, 3]
        assert np.linalg.norm(eye) == pytest.approx(views.DISTANCE)
        assert np.allclose(r[:, 2], -eye / np.linalg.norm(eye))   # forward points at the origin
        assert r[2, 1] < 0 and abs(r[2, 0]) < 1e-12               # image down has -Z, right is level
        elev = np.arcsin(eye[2] / views.DISTANCE)
        assert views.TRAIN_ELEVATION[0] <= elev <= views.TRAIN_ELEVATION[1]
    assert np.allclose(views.train_views(50, 64, seed=3)[7].c2w, vs[7].c2w)
    assert not np.allclose(views.train_views(50, 64, seed=4)[7].c2w, vs[7].c2w)
    for split, elevation in (("val", views.VAL_ELEVATION), ("test", views.TEST_ELEVATION)):
        eyes = np.array([v.c2w[:3, 3] for v in views.circle_views(split, 8, 64, seed=0)])
        assert np.allclose(eyes[:, 2], views.DISTANCE * np.sin(elevation))
        az = np.sort(np.mod(np.arctan2(eyes[:, 1], eyes[:, 0]), 2 * np.pi))
        assert np.allclose(np.diff(az), 2 * np.pi / 8)


def test_nerfactor_metadata_round_trips_through_the_reader_camera():
    v = views.train_views(3, 48, seed=0)[2]
    meta = views.nerfactor_metadata(v)
    gl = np.array([float(x) for x in meta["cam_transform_mat"].split(",")]).reshape(4, 4)
    f = focal_from_fov(meta["cam_angle_x"], meta["imw"])
    cam = from_opengl_c2w(gl, meta["imw"], meta["imh"], f, f, 24.0, 24.0)
    assert np.allclose(cam.c2w, v.c2w, atol=1e-12) and f == pytest.approx(v.focal)
    # the unit sphere's silhouette lies inside the image
    d = trimesh.creation.icosphere(3).vertices
    uv, depth = cam.project(d)
    assert (depth > 0).all() and uv.min() > 0 and uv.max() < 48


def test_sky_sun_and_olat_probe_energy():
    img = sky.procedural_sky(128, 256)
    assert img.shape == (128, 256, 3) and img.min() > 0
    omega = lights.texel_solid_angles(128, 256)
    hot = img.mean(-1) > 100
    assert (img[hot].mean(-1) * omega[hot]).sum() / 0.92 == pytest.approx(sky.SUN_IRRADIANCE, rel=0.02)
    r, c = np.unravel_index(np.argmax(img.mean(-1)), img.shape[:2])
    d = lights.texel_directions(128, 256)[r, c]
    assert np.degrees(np.arccos(d @ sky.sun_direction())) < 2.5
    for row, col in ((0, 0), (7, 13), (15, 31)):
        probe, radiance = sky.olat_probe(row, col)
        h, w = probe.shape[:2]
        e = (probe[..., 0] * lights.texel_solid_angles(h, w)).sum()
        assert e == pytest.approx(np.pi, rel=1e-5)           # irradiance pi from the texel
        assert np.argwhere(probe[..., 0] > 0).min(0).tolist() == [row * 8, col * 8]


def test_a_crashing_llvm_falls_back_to_scalar_without_killing_the_caller():
    """With the machine image's LLVM 15 (or a bogus library) Dr.Jit aborts; the probe runs in a
    child process, so the choice comes back as scalar_rgb."""
    bad = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=bad if os.path.exists(bad) else "/nonexistent/libLLVM.so")
    env.pop("LTRACE_MI_VARIANT", None)
    code = "from ltcli.synth.variant import mitsuba; print(mitsuba().variant())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0 and out.stdout.strip().splitlines()[-1] == "scalar_rgb"
    env["LTRACE_MI_VARIANT"] = "cuda_ad_rgb"
    code = "from ltcli.synth.variant import chosen_variant; chosen_variant()"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "LTRACE_MI_VARIANT must be one of" in out.stderr
