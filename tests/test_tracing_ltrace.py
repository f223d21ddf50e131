"""L-Tracing: torch reference vs Numba kernel, both rules, the supplementary's rate and bound,
and the numerical extremes of issue 4, each against an analytic truth."""

import math

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.lights import LightGrid
from ltcli.sdf.analytic import Box, Plane, Scaled, Shell, Sphere, Union, torus_box_scene
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.params import (ARRIVED, BACKFACING, HIT_OTHER, HIT_SELF, TIMEOUT_OCCLUDED, TIMEOUT_VISIBLE,
                                  LTraceParams, iteration_bound, start_distances)

RNG = np.random.default_rng(1)


def _surface_points(sdf, n):
    x = torch.as_tensor(RNG.uniform(-1, 1, (4 * n, 3)))
    for _ in range(8):
        x = x - sdf(x)[:, None] * sdf.normal(x)
    x = x[sdf(x).abs() < 1e-9][:n]
    return x.numpy().astype(np.float32), sdf.normal(x).numpy().astype(np.float32)


@pytest.fixture(scope="module")
def torus_box():
    sdf = torus_box_scene()
    return sdf, sdf.to_grid(96, 1.0), *_surface_points(sdf, 80)


@pytest.mark.parametrize("params", [
    LTraceParams(), LTraceParams(rule="paper"), LTraceParams(relax=1.6, iters=40),
    LTraceParams(adaptive=1e-3, adaptive_cap=300), LTraceParams(lipschitz=1.5), LTraceParams(start=0.5),
    LTraceParams(iters=5), LTraceParams(tail=0),
])
def test_numba_kernel_matches_torch_reference_on_decisions(torus_box, params):
    _, grid, pts, nrm = torus_box
    dirs = LightGrid(8, 16).directions
    a = trace_visibility(grid, pts, nrm, dirs, params, backend="numba")
    b = trace_visibility(grid, pts, nrm, dirs, params, backend="torch")
    assert a.rays == b.rays > 3000
    np.testing.assert_array_equal(a.status, b.status)  # the same float32 operations in the same order
    np.testing.assert_array_equal(a.steps, b.steps)


@pytest.mark.parametrize("params", [LTraceParams(), LTraceParams(rule="paper"), LTraceParams(relax=1.6, iters=40)])
def test_numba_kernel_matches_torch_reference_on_an_int16_grid(torus_box, params):
    """Above QUANTIZE_ABOVE the grid is int16 codes x scale (the kernel's 32-bit pair gathers)."""
    from ltcli.sdf.grid import QUANTIZE_ABOVE
    sdf, _, pts, nrm = torus_box
    grid = sdf.to_grid(QUANTIZE_ABOVE + 4, 1.0)
    assert grid.codes.dtype == torch.int16
    dirs = LightGrid(8, 16).directions
    a = trace_visibility(grid, pts, nrm, dirs, params, backend="numba")
    b = trace_visibility(grid, pts, nrm, dirs, params, backend="torch")
    assert a.rays == b.rays > 3000
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.steps, b.steps)


def _plane_ray(phi_deg, t0=1.0):
    """Point at the origin on the plane z=0, light at elevation phi; start at distance t0."""
    ph = math.radians(phi_deg)
    w = np.array([[math.cos(ph), 0.0, math.sin(ph)]], np.float32)
    return np.zeros((1, 3), np.float32), np.array([[0, 0, 1.0]], np.float32), w


PHIS = np.array([0.1, 0.5, 1.0, 5.0, 20.0, 45.0, 80.0, 90.0])


def test_plane_steps_equal_the_supplementary_bound():
    """On a plane hit at angle phi the residual shrinks by exactly (1 - sin phi) per step, so the
    steps to arrive within q equal N = ceil(log(q/eps0)/log(1 - sin phi)): the bound suffices.
    One point at the origin of the plane z = 0, one light per angle phi (0.1 deg .. 90 deg)."""
    x, n = np.zeros((1, 3), np.float32), np.array([[0, 0, 1.0]], np.float32)
    ph = np.radians(PHIS)
    w = np.stack([np.cos(ph), np.zeros_like(ph), np.sin(ph)], 1).astype(np.float32)
    s = w[:, 2].astype(np.float64)
    for q in (1e-2, 1e-4):
        res = trace_visibility(Plane(), x, n, w, LTraceParams(rule="paper", iters=65535, offset=q, start=1.0),
                               backend="torch")
        bound = np.maximum(iteration_bound(q, 1.0, s), 1)
        assert (res.status[0] == ARRIVED).all()
        assert (np.abs(res.steps[0].astype(float) - bound) <= 1).all(), (res.steps[0], bound)
        assert (res.steps[0] <= bound + 1).all()  # the bound is enough
    # adaptive: the per-ray budget from the bound always arrives, for the converge rule too
    pa = LTraceParams(iters=1, adaptive=1e-3, offset=1e-3, adaptive_cap=65535, start=1.0)
    ra = trace_visibility(Plane(), x, n, w, pa, backend="torch")
    assert np.isin(ra.status[0], (ARRIVED, HIT_SELF)).all()


@pytest.mark.parametrize("phi", [0.1, 1.0, 5.0, 20.0])
def test_linear_convergence_ratio_is_one_minus_sin_phi(phi):
    """Estimate the per-step ratio from the steps needed for q1 and q2 = q1 * rho^m (q1 placed
    mid-way between two integer step counts) and compare the rate with 1 - sin(phi) (1 %)."""
    x, n, w = _plane_ray(phi)
    rho = 1.0 - float(w[0, 2])
    m = int(min(400, math.log(1e-25) / math.log(rho)))
    k_mid = math.floor(math.log(0.5) / math.log(rho)) + 0.5
    q1 = rho**k_mid
    q2 = q1 * rho**m
    ks = []
    for q in (q1, q2):
        res = trace_visibility(Plane(), x, n, w, LTraceParams(rule="paper", iters=65535, offset=q, start=1.0),
                               backend="torch")
        ks.append(int(res.steps[0, 0]))
    rho_hat = (q2 / q1) ** (1.0 / (ks[1] - ks[0]))
    assert abs(math.log(rho_hat) / math.log(rho) - 1.0) < 0.01


def test_converge_rule_certifies_grazing_timeouts_the_paper_rule_shadows():
    x, n, w = _plane_ray(1.0)
    paper = trace_visibility(Plane(), x, n, w, LTraceParams(rule="paper"), backend="torch")
    conv = trace_visibility(Plane(), x, n, w, LTraceParams(), backend="torch")
    assert paper.vis[0, 0] == 0 and paper.status[0, 0] == TIMEOUT_OCCLUDED
    assert conv.vis[0, 0] == 1 and conv.status[0, 0] == TIMEOUT_VISIBLE
    # a box hovering over the floor in the grazing light's path: both rules say occluded
    scene = Union(Plane(), Box(center=(0.3, 0, 0.02), half=(0.05, 0.5, 0.01)))
    for rule in ("paper", "converge"):
        r = trace_visibility(scene, x, n, _plane_ray(4.0)[2], LTraceParams(rule=rule), backend="torch")
        assert r.vis[0, 0] == 0


def test_tail_check_finishes_a_march_parallel_to_a_wall_and_still_finds_occluders():
    """x on the floor 4e-3 from a tall wall, light straight up: the march runs parallel to the
    wall with steps f = 4e-3 (260 steps to arrive), so N = 20 times out and the tangent-plane
    test fails (f << r n.w). The tail check (at most 32 steps of >= r/32) finishes the segment:
    visible, as the open sky above truly is. A 0.04-thick slab across the ray below the stall
    (thicker than r/32 = 0.03) is found by the tail: occluded."""
    wall = Box(center=(0.3, 0, 0.6), half=(0.1, 0.5, 0.6))
    x = np.array([[0.196, 0, 0]], np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    w = np.array([[0, 0, 1]], np.float32)
    scene = Union(Plane(), wall)
    no_tail = trace_visibility(scene, x, n, w, LTraceParams(tail=0), backend="torch")
    assert no_tail.vis[0, 0] == 0 and no_tail.status[0, 0] == TIMEOUT_OCCLUDED
    tail = trace_visibility(scene, x, n, w, LTraceParams(), backend="torch")
    assert tail.vis[0, 0] == 1 and tail.status[0, 0] == TIMEOUT_VISIBLE
    assert 20 < tail.steps[0, 0] <= 20 + 33
    slab = Box(center=(0.0, 0, 0.5), half=(0.199, 0.5, 0.02))
    occ = trace_visibility(Union(Plane(), wall, slab), x, n, w, LTraceParams(), backend="torch")
    assert occ.vis[0, 0] == 0 and occ.status[0, 0] == HIT_OTHER
    # the Numba kernel takes the same decisions on the baked scenes
    for sdf, want in ((scene, 1), (Union(Plane(), wall, slab), 0)):
        g = sdf.to_grid(128, 1.0)
        assert trace_visibility(g, x, n, w, LTraceParams(), backend="numba").vis[0, 0] == want


def test_start_is_the_earlier_exit_of_the_sphere_and_the_grid_box():
    x = np.array([[0, 0, 0], [0, 0, 0], [0.2, 0, 0], [0, 0, 0]], np.float32)
    w = np.array([[1, 0, 0], [1, 1, 0], [-1, 0, 0], [0, 0, -1]], np.float32)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    t = start_distances(x, w, LTraceParams(), box=0.5)
    np.testing.assert_allclose(t, [0.5, 0.5 * math.sqrt(2), 0.7, 0.5], rtol=1e-6)
    np.testing.assert_allclose(start_distances(x, w, LTraceParams(), box=2.0), [1.05, 1.05, 1.25, 1.05], rtol=1e-6)
    np.testing.assert_allclose(start_distances(x, w, LTraceParams(start=0.3), box=0.1), 0.3)


def test_points_on_inside_outside_a_sphere():
    """A lone convex sphere: every front-facing light is visible from points on, slightly
    inside and slightly outside it; from points deep inside, every march hits the surface."""
    sph = Sphere(radius=0.5)
    d = RNG.normal(size=(60, 3))
    nrm = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    dirs = LightGrid(8, 16).directions
    front = (nrm.astype(np.float64) @ dirs.T) > 0
    for depth in (0.0, -2e-4, 2e-4):
        pts = (nrm * (0.5 + depth)).astype(np.float32)
        r = trace_visibility(sph, pts, nrm, dirs, LTraceParams(), backend="torch")
        assert (r.status[~front] == BACKFACING).all() and (r.vis[~front] == 0).all()
        assert r.vis[front].all(), (depth, r.vis[front].mean())
    # deeper than --radius: not a surface point; the march stops on the sphere, never arrives
    pts = (nrm * 0.45).astype(np.float32)
    r = trace_visibility(sph, pts, nrm, dirs, LTraceParams(rule="paper"), backend="torch")
    assert not r.vis.any()


def test_lights_exactly_at_the_horizon_are_not_traced():
    x = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    w = np.array([[1, 0, 0], [0, 1, 0], [0.0, 0.0, -1.0], [1, 0, 1e-6]], np.float32)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    r = trace_visibility(Plane(), x, n, w, LTraceParams(), backend="torch")
    assert r.status[0, :3].tolist() == [BACKFACING] * 3 and r.vis[0, :3].tolist() == [0, 0, 0]
    assert r.status[0, 3] != BACKFACING  # 1e-6 above: traced, and certified visible
    assert r.vis[0, 3] == 1


def test_rays_tangent_to_a_sphere():
    """Floor point, occluding sphere of radius 0.2 at height 0.5 above x + 0.5 e_x: rays passing
    1e-3 above the tangent are visible, rays 1e-3 inside it are occluded."""
    c = np.array([0.5, 0.0, 0.5])
    scene = Union(Plane(), Sphere(c, 0.2))
    x = np.zeros((2, 3), np.float32)
    n = np.tile(np.array([[0, 0, 1]], np.float32), (2, 1))
    dist = np.linalg.norm(c)
    ang = math.asin(0.2 / dist)
    base = math.atan2(c[2], c[0])
    ws = []
    for extra in (+1e-3, -1e-3):  # angular offset so the ray clears / enters the sphere by ~1e-3
        a = base + ang + extra / dist
        ws.append([math.cos(a), 0.0, math.sin(a)])
    w = np.array(ws, np.float32)
    for rule in ("paper", "converge"):
        r = trace_visibility(scene, x[:1], n[:1], w, LTraceParams(rule=rule, iters=400), backend="torch")
        assert r.vis[0].tolist() == [1, 0], rule


def test_thin_shell_thinner_than_eps_still_occludes():
    shell = Shell(Sphere((0, 0, 0.4), 0.2), 5e-5)  # thickness 5e-5 < eps = 1e-4
    scene = Union(Plane(), shell)
    x = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    w = np.array([[0, 0, 1], [0.3, 0, 1], [1, 0, 0.2]], np.float32)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    for be_sdf, be in ((scene, "torch"),):
        r = trace_visibility(be_sdf, x, n, w, LTraceParams(iters=200), backend=be)
        assert r.vis[0].tolist() == [0, 0, 1]
        assert r.status[0, 0] == HIT_OTHER


def test_overshooting_sdf_tunnels_without_lipschitz_and_not_with_it():
    """f = 1.5 * true distance; a 0.02-thick slab over the point: the first unscaled step jumps
    over the slab (false visible); --lipschitz 1.5 restores a safe march (occluded)."""
    slab = Box(center=(0, 0, 0.31), half=(0.5, 0.5, 0.01))
    scene = Scaled(Union(Plane(), slab), 1.5)
    x = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1]], np.float32)
    w = np.array([[0, 0, 1]], np.float32)
    naive = trace_visibility(scene, x, n, w, LTraceParams(), backend="torch")
    safe = trace_visibility(scene, x, n, w, LTraceParams(lipschitz=1.5), backend="torch")
    assert naive.vis[0, 0] == 1
    assert safe.vis[0, 0] == 0 and safe.status[0, 0] == HIT_OTHER


def test_relaxed_marching_is_safe(torus_box):
    """Over-relaxation with Keinert's fallback changes no decision once converged (it does not
    shorten marches that end on a surface point; the benchmark reports its step counts)."""
    _, grid, pts, nrm = torus_box
    dirs = LightGrid(8, 16).directions
    plain = trace_visibility(grid, pts, nrm, dirs, LTraceParams(iters=200), backend="numba")
    relax = trace_visibility(grid, pts, nrm, dirs, LTraceParams(iters=200, relax=1.6), backend="numba")
    traced = plain.status != BACKFACING
    assert np.mean(plain.vis[traced] == relax.vis[traced]) > 0.999


def test_bad_input_raises_one_line_errors():
    with pytest.raises(LtraceError):
        LTraceParams(rule="strict")
    with pytest.raises(LtraceError):
        LTraceParams(relax=2.5)
    with pytest.raises(LtraceError):
        trace_visibility(Plane(), np.full((1, 3), np.nan), np.ones((1, 3)), np.ones((1, 3)), LTraceParams())
    with pytest.raises(LtraceError):
        trace_visibility(Plane(), np.zeros((1, 3)), np.ones((1, 3)), np.ones((1, 3)), LTraceParams(), backend="numba")


def test_compare_tracers_scores_an_analytic_field_and_its_grid_against_exact_sphere_shadows():
    """``compare_tracers`` (``ltrace bench surface-visibility``): a ball beside a smaller one, points
    on the big ball, truth from the closed-form ray-sphere test. The analytic field (torch tracer)
    and its 128^3 grid (Numba) both match the truth, and the truth has shadows to miss."""
    from ltcli.lights import LightGrid
    from ltcli.sdf.analytic import Sphere, Union
    from ltcli.sdf.grid import GridSDF
    from ltcli.tracing.surface_bench import compare_tracers

    big, small = Sphere((0.0, 0.0, 0.0), 0.4), Sphere((0.75, 0.0, 0.0), 0.3)
    field = Union(big, small)
    k = np.arange(400) + 0.5
    phi, z = np.pi * (1 + 5 ** 0.5) * k, 1 - 2 * k / 400
    nrm = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z], 1)
    pts = (0.4 * nrm).astype(np.float32)
    keep = np.linalg.norm(pts - small.center, axis=1) > 0.35           # not where the balls nearly touch
    pts, nrm = pts[keep], nrm[keep].astype(np.float32)
    dirs = LightGrid(16, 32).directions.astype(np.float32)
    oc = pts[:, None, :] - small.center                                # ray p + t w against the small ball
    b = (oc * dirs[None]).sum(-1)
    disc = b ** 2 - ((oc ** 2).sum(-1) - small.radius ** 2)
    truth = ~((disc > 0) & (-b - np.sqrt(np.maximum(disc, 0)) > 0))
    front = nrm @ dirs.T > 0
    assert 0.03 < 1 - truth[front].mean()                              # shadows on >= 3 % of the pairs
    out = compare_tracers({"field": field, "grid": GridSDF.from_function(field, res=128)}, pts, nrm, dirs,
                          {"exact": truth.astype(np.float32)}, LTraceParams())
    assert (out["field"]["tracer"], out["grid"]["tracer"]) == ("torch", "numba")
    assert out["field"]["rays"] == out["grid"]["rays"] == int(front.sum())
    for name in out:
        assert out[name]["agree"]["exact"] > 0.995 and out[name]["seconds"] > 0
    assert out["field"]["agree_with"]["grid"] > 0.995
