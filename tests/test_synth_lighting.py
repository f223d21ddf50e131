"""Mitsuba renders against closed forms: the probe-texel convention, cast shadows, energy.

Mitsuba runs in-process only with a variant whose child-process probe passed
(``ltcli.synth.variant``), so an LLVM abort can never kill pytest.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from ltcli import lights
from ltcli.synth import sky
from ltcli.synth.geometry import Part
from ltcli.synth.render import DIRECT_MAX_DEPTH, Renderer
from ltcli.synth.views import View, look_at


def _part(mesh: trimesh.Trimesh, albedo: float, name: str, smooth: bool) -> Part:
    return Part(name, np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                np.full((len(mesh.vertices), 3), albedo), bsdf="diffuse", smooth=smooth)


def _sphere(albedo: float) -> Part:
    return _part(trimesh.creation.icosphere(5, radius=0.5), albedo, "sphere", smooth=True)


def _straight(x: np.ndarray, a: np.ndarray) -> np.ndarray:
    return x / np.maximum(a, 1e-6)[..., None]


@pytest.mark.parametrize("texel", [(5, 9), (10, 25), (2, 17)])
def test_hot_texel_lights_its_direction(texel):
    """A Lambertian sphere under one hot 16x32 texel: on the fully lit cap, radiance is
    a * (n . w) with w the texel's mean direction, so a least-squares fit of radiance against the
    world normal (Mitsuba's sh_normal AOV) recovers w; it must point at lights.uv_to_direction of
    that texel within half a texel (measured: 0.14-0.18 deg; a texel is 11.25 deg)."""
    row, col = texel
    probe, _ = sky.olat_probe(row, col)
    target = lights.uv_to_direction(np.array([(col + 0.5) / 32, (row + 0.5) / 16]))
    eye = 3.0 * (target + np.array([0.0, 0.0, 0.05]))          # look from near the light
    view = View("v", "test", look_at(eye), 64)
    frame = Renderer([_sphere(0.8)], spp=64, max_depth=DIRECT_MAX_DEPTH).render(view, probe, aovs=True)
    inside = (frame.alpha > 0.999) & (frame.aov_alpha > 0.999)
    n = _straight(frame.normal, frame.aov_alpha)[inside]
    radiance = frame.rgb[inside].mean(axis=1)
    lit = radiance > 0.4 * radiance.max()                      # stay clear of the terminator
    assert lit.sum() > 200
    x, *_ = np.linalg.lstsq(n[lit], radiance[lit], rcond=None)
    w = x / np.linalg.norm(x)
    err = np.degrees(np.arccos(np.clip(w @ target, -1, 1)))
    assert err < 0.5 * 180.0 / 16, f"lit direction {w} is {err:.2f} deg from texel {texel} {target}"
    r, c = lights.direction_to_texel(w, 16, 32)
    assert (int(r), int(c)) == texel
    # OLAT scaling: the texel's irradiance is pi, so a = albedo * E / pi = 0.8
    assert abs(np.linalg.norm(x) - 0.8) < 0.03
    # the brightest normals point at the texel too
    top = n[np.argsort(radiance)[-20:]].mean(axis=0)
    assert np.degrees(np.arccos(top @ target / np.linalg.norm(top))) < 180.0 / 16


def test_post_shadow_falls_opposite_the_light():
    """Plate (top at z = 0) with a 0.6 tall post, lit by one texel at elevation e, azimuth phi:
    the shadow on the plate (located with the position AOV) points to phi + pi and is about
    0.6 / tan(e) long."""
    row, col = 4, 12
    probe, _ = sky.olat_probe(row, col)
    u, v = (col + 0.5) / 32, (row + 0.5) / 16
    phi, elev = 2 * np.pi * (0.5 - u), np.pi / 2 - np.pi * v
    plate = trimesh.creation.box([2.0, 2.0, 0.04], trimesh.transformations.translation_matrix([0, 0, -0.02]))
    post = trimesh.creation.box([0.1, 0.1, 0.6], trimesh.transformations.translation_matrix([0, 0, 0.305]))
    parts = [_part(plate, 0.5, "plate", False), _part(post, 0.5, "post", False)]
    view = View("v", "test", look_at(np.array([0.05, -0.4, 3.0])), 96)
    frame = Renderer(parts, spp=32, max_depth=DIRECT_MAX_DEPTH).render(view, probe, aovs=True)
    p = _straight(frame.position, frame.aov_alpha)
    radiance = frame.rgb.mean(axis=2)
    on_plate = (frame.aov_alpha > 0.999) & (np.abs(p[..., 2]) < 1e-3) & (np.abs(p[..., :2]).max(-1) > 0.08)
    lit_level = np.median(radiance[on_plate])
    shadow = on_plate & (radiance < 0.2 * lit_level)
    assert shadow.sum() > 30
    xy = p[shadow][:, :2]
    azimuth = np.arctan2(xy[:, 1].mean(), xy[:, 0].mean())
    diff = np.degrees(np.angle(np.exp(1j * (azimuth - (phi + np.pi)))))
    assert abs(diff) < 8.0, f"shadow azimuth {np.degrees(azimuth):.1f} vs expected {np.degrees(phi + np.pi):.1f}"
    length = np.linalg.norm(xy, axis=1).max()
    expected = 0.6 / np.tan(elev)
    assert abs(length - expected) < 0.12, f"shadow length {length:.3f} vs 0.6/tan(e) = {expected:.3f}"
    # and nothing on the light's side of the post is dark
    toward = on_plate & ((p[..., :2] @ np.array([np.cos(phi), np.sin(phi)])) > 0.1)
    assert (radiance[toward] > 0.5 * lit_level).mean() > 0.99


def test_white_furnace_sphere_renders_rho_times_L():
    """A Lambertian sphere of albedo rho in a constant environment L renders rho * L at every
    covered pixel (convex: no interreflection), within Monte Carlo noise."""
    rho, radiance = 0.6, 1.5
    view = View("v", "test", look_at(np.array([1.0, -2.5, 1.2])), 48)
    frame = Renderer([_sphere(rho)], spp=64).render(view, sky.constant_probe(radiance))
    inside = frame.alpha > 0.999
    assert inside.sum() > 300
    vals = frame.rgb[inside]
    expected = rho * radiance
    assert abs(vals.mean() - expected) < 0.01 * expected
    # 64 spp: measured per-pixel noise ~3.2 %, worst pixel ~12 % (no bias, no structure)
    assert vals.std() < 0.05 * expected
    assert np.abs(vals - expected).max() < 0.2 * expected
    # coverage-weighted at the silhouette: premultiplied radiance = alpha * rho * L
    edge = (frame.alpha > 0.2) & (frame.alpha < 0.8)
    assert np.abs(frame.rgb[edge].mean(1) / frame.alpha[edge] - expected).mean() < 0.05 * expected


def test_scalar_variant_renders_the_same_closed_form():
    """The fallback variant (what a machine without libLLVM >= 17 gets) passes the furnace test
    too; it runs in a child process because the variant is chosen once per process."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, trimesh\n"
        "from ltcli.synth import sky\n"
        "from ltcli.synth.geometry import Part\n"
        "from ltcli.synth.render import Renderer\n"
        "from ltcli.synth.views import View, look_at\n"
        "m = trimesh.creation.icosphere(4, radius=0.5)\n"
        "p = Part('s', m.vertices, m.faces, np.full((len(m.vertices), 3), 0.6), bsdf='diffuse', smooth=True)\n"
        "r = Renderer([p], spp=16)\n"
        "f = r.render(View('v', 'test', look_at(np.array([1.0, -2.5, 1.2])), 24), sky.constant_probe(1.5), aovs=True)\n"
        "inside = f.alpha > 0.999\n"
        "print(r.mi.variant(), f.rgb[inside].mean(), (f.albedo[f.aov_alpha > 0.999]).mean())\n"
    )
    env = dict(os.environ, LTRACE_MI_VARIANT="scalar_rgb")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    variant, mean, albedo = out.stdout.split()
    assert variant == "scalar_rgb"
    assert float(mean) == pytest.approx(0.9, rel=0.02) and float(albedo) == pytest.approx(0.6, abs=1e-5)
