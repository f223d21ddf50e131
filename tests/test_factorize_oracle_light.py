"""The oracle scene's light (``ltrace synth --oracle``): piecewise constant on the 16x32 grid, so
the 16x32 light *is* what Mitsuba renders with, and ltrace's shading integral reproduces a
Mitsuba render of a Lambertian sphere under it (independent truth: Mitsuba's own integration
of the envmap)."""

import math

import numpy as np
import torch
import trimesh

from ltcli import lights
from ltcli.io.probes import resample_probe
from ltcli.lights import LightGrid
from ltcli.reflectance.shading import contributing_pairs, shade
from ltcli.synth import sky
from ltcli.synth.geometry import Part
from ltcli.synth.render import DIRECT_MAX_DEPTH, Renderer
from ltcli.synth.views import View, look_at


def test_grid_probe_resamples_back_to_the_grid_light_exactly():
    light = sky.oracle_light()
    assert light.shape == (16, 32, 3) and (light > 0).all()
    # no sun disk: the brightest texel holds a small share of the power
    power = (light.mean(-1) * lights.texel_solid_angles()).ravel()
    assert power.max() < 0.05 * power.sum()
    probe = sky.grid_probe(light)
    assert probe.shape == (16 * sky.GRID_UPSAMPLE, 32 * sky.GRID_UPSAMPLE, 3)
    np.testing.assert_allclose(resample_probe(probe, 16, 32), light, rtol=1e-5)
    # texel (row, col) covers its own directions: a fine pixel's centre maps back to the texel
    fine = lights.texel_directions(*probe.shape[:2]).reshape(-1, 3)
    r, c = lights.direction_to_texel(fine, 16, 32)
    np.testing.assert_array_equal(probe.reshape(-1, 3), light[r, c])


def test_shading_integral_matches_mitsuba_under_the_grid_light():
    """A convex Lambertian sphere (V = 1 on every front-facing texel): ltrace's sum over texel
    centres, at Mitsuba's own shading normals, against Mitsuba's envmap integration at 64 spp.
    Measured: summed ratio 0.9994-0.9999 per channel, per-pixel RMS 2.8 % (64 spp Monte Carlo
    noise)."""
    grid = LightGrid(16, 32)
    light = sky.oracle_light()
    mesh = trimesh.creation.icosphere(5, radius=0.5)
    part = Part("sphere", np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                np.full((len(mesh.vertices), 3), 0.6), bsdf="diffuse", smooth=True)
    view = View("v", "test", look_at(np.array([1.0, -2.0, 1.2])), 48)
    frame = Renderer([part], spp=64, max_depth=DIRECT_MAX_DEPTH).render(view, sky.grid_probe(light), aovs=True)
    inside = (frame.alpha > 0.999) & (frame.aov_alpha > 0.999)
    n = frame.normal[inside] / frame.aov_alpha[inside][:, None]
    n = torch.as_tensor(n / np.linalg.norm(n, axis=1, keepdims=True), dtype=torch.float64)
    pairs = contributing_pairs(n, None, grid)
    ours = shade(torch.as_tensor(light.reshape(-1, 3), dtype=torch.float64), pairs,
                 torch.full((len(pairs.point), 1), 0.6 / math.pi, dtype=torch.float64)).numpy()
    ref = frame.rgb[inside]
    assert inside.sum() > 400
    ratio = ours.sum(0) / ref.sum(0)
    assert np.abs(ratio - 1).max() < 0.01, ratio
    assert np.sqrt(np.mean((ours / ref - 1) ** 2)) < 0.04
