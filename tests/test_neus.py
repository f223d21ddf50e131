"""NeuS rendering and training against closed-form truths (analytic sphere SDF and renders)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import neus_sphere_scene as scene
from ltcli.errors import LtraceError
from ltcli.fields import FieldConfig, SurfaceField, build_field
from ltcli.metrics.image import psnr
from ltcli.neus.config import TrainConfig, preset
from ltcli.neus.hitpoints import render_hits
from ltcli.neus.occupancy import OccupancyGrid
from ltcli.neus.regularizers import (NORMAL_L1_EPS, camera_centres, facing_no_camera, hidden_area, normal_smoothness,
                                     projected_points, surface_points)
from ltcli.neus.renderer import RenderConfig, band_sections, render_rays
from ltcli.neus.sampling import near_far_box, near_far_sphere, sample_pdf
from ltcli.neus.model import NeuSModel
from ltcli.neus.schedule import cos_anneal_ratio, lr_factor, sharpness_floor, smoothness_factor
from ltcli.neus.trainer import MAX_MASK_OPAQUE, Trainer, mask_loss, mask_opaque_level
from ltcli.neus.views import RayBank, render_view


class ExactSphere(SurfaceField):
    """|x - c| - r with a constant color; the analytic reference field."""

    def __init__(self, r: float = 0.5, color=(0.2, 0.4, 0.6)) -> None:
        super().__init__()
        self.r = r
        self.c = torch.tensor(color)

    def sdf_and_features(self, x):
        return x.norm(dim=-1) - self.r, x.new_zeros(len(x), 0)

    def sdf_gradient(self, x, *, create_graph):
        return x.norm(dim=-1) - self.r, x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12), x.new_zeros(len(x), 0)

    def radiance(self, x, normals, view_dirs, features):
        return self.c.expand(len(x), 3)


def _rays():
    o = torch.tensor([[0.013, 0.0, -3.0], [0.0, 0.3, -3.0], [0.0, 0.9, -3.0], [2.0, 2.0, 2.0]])
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    return o, d


def _analytic_depth(o, d, r=0.5):
    b = (o * d).sum(-1)
    disc = b ** 2 - ((o ** 2).sum(-1) - r ** 2)
    return torch.where(disc > 0, -b - disc.clamp_min(0).sqrt(), torch.full_like(b, math.inf))


def test_schedule_is_the_paper_schedule_scaled_to_the_iteration_count():
    assert lr_factor(0, 150_000) == 0.0
    assert lr_factor(2500, 150_000) == pytest.approx(0.5)
    assert lr_factor(5000, 150_000) == pytest.approx(1.0)
    assert lr_factor(150_000, 150_000) == pytest.approx(0.1)          # 5e-4 -> 5e-5
    assert lr_factor(50, 1500) == pytest.approx(1.0)                  # same shape at 1/100 of the length
    after = [lr_factor(s, 1500) for s in range(50, 1501, 50)]
    assert all(a >= b for a, b in zip(after, after[1:]))
    assert cos_anneal_ratio(0, 100, 0.5) == 0 and cos_anneal_ratio(25, 100, 0.5) == 0.5
    assert cos_anneal_ratio(99, 100, 0.5) == 1.0 and cos_anneal_ratio(3, 100, 0.0) == 1.0


def test_exponential_decay_loses_the_same_fraction_of_the_rate_per_step():
    total, warm, final = 1100, 100, 1e-3                                  # warmup_frac 1/11: 100 steps
    f = [lr_factor(s, total, 1 / 11, final, "exp") for s in range(total + 1)]
    assert f[50] == pytest.approx(0.5) and f[100] == pytest.approx(1.0)  # the same warm-up
    assert f[600] == pytest.approx(math.sqrt(final)) and f[total] == pytest.approx(final)
    ratios = [b / a for a, b in zip(f[warm:], f[warm + 1:])]
    assert ratios == pytest.approx([final ** (1 / 1000)] * 1000)         # log-linear
    assert lr_factor(600, total, 1 / 11, final) == pytest.approx((1 + final) / 2)  # cosine: halfway
    with pytest.raises(ValueError, match="unknown decay"):
        lr_factor(600, total, 1 / 11, final, "linear")


def test_smoothness_factor_falls_log_linearly_to_its_final_ratio():
    f = [smoothness_factor(s, 1000, 1e-2) for s in range(1001)]
    assert f[0] == 1.0 and f[500] == pytest.approx(0.1) and f[1000] == pytest.approx(1e-2)
    assert [b / a for a, b in zip(f, f[1:])] == pytest.approx([1e-2 ** (1 / 1000)] * 1000)
    assert smoothness_factor(1500, 1000, 1e-2) == pytest.approx(1e-2)           # past the end: the final ratio
    assert {smoothness_factor(s, 1000, 1.0) for s in range(0, 1001, 100)} == {1.0}   # off


def test_sharpness_floor_rises_log_linearly_to_its_final_value():
    f = [sharpness_floor(s, 1000, 20.0, 2000.0) for s in range(1001)]
    assert f[0] == pytest.approx(20.0) and f[500] == pytest.approx(200.0) and f[1000] == pytest.approx(2000.0)
    assert [b / a for a, b in zip(f, f[1:])] == pytest.approx([100.0 ** (1 / 1000)] * 1000)
    assert sharpness_floor(1500, 1000, 20.0, 2000.0) == pytest.approx(2000.0)    # past the end: the final value
    assert {sharpness_floor(s, 1000, 20.0, 0.0) for s in range(0, 1001, 100)} == {0.0}   # off


@pytest.mark.parametrize("variance, floor", [(0.3, 100.0), (0.6, 100.0), (0.3, 0.0)])
def test_the_sharpness_floor_raises_s_and_the_learned_value_keeps_its_gradient(variance, floor):
    """s = max(exp(10 v), floor); ds/dv = 10 exp(10 v) whether or not the floor holds s up."""
    model = NeuSModel(ExactSphere(), init_variance=variance)
    model.s_floor.fill_(floor)
    s = model.inv_s()
    s.backward()
    learned = math.exp(10 * variance)
    assert float(s.detach()) == pytest.approx(max(learned, floor), rel=1e-5)
    assert float(model.variance.grad) == pytest.approx(10 * learned, rel=1e-5)
    other = NeuSModel(ExactSphere(), init_variance=variance)
    other.load_state_dict(model.state_dict())                  # a snapshot carries its floor
    assert torch.equal(other.inv_s(), model.inv_s().detach())


@pytest.mark.parametrize("step", [0, 5, 10])
def test_the_grid_smoothness_weight_follows_the_smoothness_factor(tmp_path, step):
    """The step's loss is the weighted sum of its terms, the grid smoothness weight times the
    factor (0.01 ** (step / 10) for final ratio 0.01), the other terms' weights as given."""
    cfg = _tiny_cfg(10, smooth_final_ratio=0.01, smooth_weight=0.5, normal_smooth_weight=0.3, eikonal_weight=0.2,
                    mask_weight=0.7, hidden_area_weight=0.4)
    tr = Trainer(cfg, RayBank.from_views(scene.views(4, 12)), [], scene.WHITE, tmp_path, progress=False)
    tr.step = step
    with torch.no_grad():                                          # rough levels: a smoothness term > 0
        for level in tr.model.field.sdf_levels:
            level.normal_(0.0, 0.01, generator=torch.Generator().manual_seed(1))
    t = tr.train_step()
    assert t["smooth"] > 0 and t["normal_smooth"] > 0 and t["hidden_area"] > 0    # 4 cameras leave some unfaced
    want = t["color"] + 0.2 * t["eikonal"] + 0.7 * t["mask"] + 0.3 * t["normal_smooth"] + 0.4 * t["hidden_area"]
    assert t["loss"] == pytest.approx(want + 0.01 ** (step / 10) * 0.5 * t["smooth"], rel=1e-5)


def test_near_far_contains_the_sphere_chord():
    o, d = _rays()
    near, far = near_far_sphere(o, d, 1.0)
    b = (o * d).sum(-1)
    disc = (b ** 2 - ((o ** 2).sum(-1) - 1.0)).clamp_min(0).sqrt()
    hit = disc > 0
    assert bool((near[hit] <= -b[hit] - disc[hit] + 1e-6).all() & (far[hit] >= -b[hit] + disc[hit] - 1e-6).all())


def test_sample_pdf_puts_samples_where_the_weight_is():
    bins = torch.linspace(0, 1, 11).expand(2, 11)
    w = torch.zeros(2, 10)
    w[0, 3] = 1.0
    w[1] = 1.0
    z = sample_pdf(bins, w, 20)
    assert bool(((z[0] >= 0.3 - 1e-3) & (z[0] <= 0.4 + 1e-3)).all())
    assert torch.allclose(z[1], torch.linspace(0.025, 0.975, 20), atol=2e-3)   # uniform weight -> uniform


def test_render_rays_on_the_exact_sphere_gives_analytic_opacity_depth_and_background():
    field = ExactSphere()
    o, d = _rays()
    bg = torch.tensor([1.0, 1.0, 1.0])
    out = render_rays(field, torch.tensor(1000.0), o, d, bg, RenderConfig(64, 64, 4, bound_radius=1.0))
    t = _analytic_depth(o, d)
    hit = torch.isfinite(t)
    assert hit.tolist() == [True, True, False, False]
    assert torch.allclose(out["weight_sum"][hit], torch.ones(2), atol=1e-3)
    # NeuS' 1e-5 guard in alpha leaves 1e-5 opacity per sample on missed rays (128 samples)
    assert torch.allclose(out["weight_sum"][~hit], torch.zeros(2), atol=128 * 1e-5 + 1e-6)
    assert torch.allclose(out["depth"][hit], t[hit], atol=5e-3)
    assert torch.allclose(out["color"][hit], field.c.expand(2, 3), atol=1e-3)
    assert torch.allclose(out["color"][~hit], bg.expand(2, 3), atol=2e-3)
    n_true = torch.nn.functional.normalize(o[hit] + t[hit, None] * d[hit], dim=-1)
    assert torch.allclose(out["normal"][hit], n_true, atol=1e-2)
    assert float(out["eikonal"]) == pytest.approx(0.0, abs=1e-10)


class BoxedSphere(ExactSphere):
    """The exact sphere with a surface box [-0.55, 0.55]^3; records every point it is queried at."""

    def __init__(self) -> None:
        super().__init__()
        self.queried: list[torch.Tensor] = []

    def surface_box(self):
        return torch.tensor([[-0.55] * 3, [0.55] * 3])

    def sdf_and_features(self, x):
        self.queried.append(x)
        return super().sdf_and_features(x)

    def sdf_gradient(self, x, *, create_graph):
        self.queried.append(x)
        return super().sdf_gradient(x, create_graph=create_graph)


def test_sampling_in_the_surface_box_queries_only_the_box_and_keeps_the_analytic_render():
    field = BoxedSphere()
    o, d = _rays()
    keep = torch.tensor([0, 1])                       # the rays that cross the box (and hit the sphere)
    out = render_rays(field, torch.tensor(1000.0), o[keep], d[keep], torch.ones(3),
                      RenderConfig(32, 32, 2, bound_radius=1.0, sample_in_box=True))
    t = _analytic_depth(o[keep], d[keep])
    assert torch.allclose(out["weight_sum"], torch.ones(2), atol=1e-3)
    assert torch.allclose(out["depth"], t, atol=2e-3)
    pts = torch.cat(field.queried)
    # samples and section mid-points: inside the box up to half a coarse step (1.1 / 32 / 2)
    assert float(pts.abs().max()) <= 0.55 + 0.5 * 1.1 / 32 + 1e-6
    assert float(pts[:, 2].min()) < -0.5                 # ... and they do cover the box's depth


class ShadedSphere(ExactSphere):
    """The exact sphere with a position-dependent color; counts the points it shades."""

    def __init__(self) -> None:
        super().__init__()
        self.shaded = 0

    def radiance(self, x, normals, view_dirs, features):
        self.shaded += len(x)
        return 0.5 + 0.4 * torch.sin(3.0 * x)


@pytest.mark.parametrize("min_weight", [1e-4, 1e-2])
def test_shading_only_weighted_samples_changes_colors_by_less_than_the_skipped_weight(min_weight):
    o, d = _rays()
    cfg = RenderConfig(64, 64, 4, bound_radius=1.0)
    full_field, skip_field = ShadedSphere(), ShadedSphere()
    bg = torch.tensor([1.0, 1.0, 1.0])
    full = render_rays(full_field, torch.tensor(300.0), o, d, bg, cfg)
    cfg.min_shade_weight = min_weight
    skip = render_rays(skip_field, torch.tensor(300.0), o, d, bg, cfg)
    n_samples = 4 * 128
    assert full_field.shaded == n_samples and 0 < skip_field.shaded < n_samples / 4
    # every skipped sample shows the background: at most its weight times |color - background| <= 0.9
    assert float((skip["color"] - full["color"]).abs().max()) <= 0.9 * 128 * min_weight
    assert torch.equal(skip["weight_sum"], full["weight_sum"]) and torch.equal(skip["depth"], full["depth"])


def test_band_sections_are_those_that_straddle_the_zero_level_or_end_within_the_band():
    sdf = torch.tensor([[0.5, 0.2, 0.04, -0.01, -0.3, -0.6],      # crossing between 3rd and 4th
                        [0.5, 0.3, 0.2, 0.1, 0.06, 0.03],         # approaching, last end within
                        [0.5, 0.3, 0.5, 0.3, 0.2, 0.2]])           # never near
    keep = band_sections(sdf, 0.05)
    assert keep.tolist() == [[False, True, True, True, False, False],
                             [False, False, False, False, True, True],
                             [False] * 6]


def test_surface_points_are_the_analytic_intersections_of_the_opaque_rays():
    o, d = _rays()
    out = render_rays(ExactSphere(), torch.tensor(1000.0), o, d, torch.ones(3), RenderConfig(64, 64, 4, bound_radius=1.0))
    pts = surface_points(o, d, out["depth"], out["weight_sum"])
    t = _analytic_depth(o, d)
    hit = torch.isfinite(t)
    assert torch.allclose(pts, o[hit] + t[hit, None] * d[hit], atol=5e-3)


def test_normal_smoothness_is_the_curvature_of_the_sphere_and_zero_on_a_plane():
    gen = torch.Generator().manual_seed(0)
    r, sigma = 0.5, 0.01
    pts = torch.nn.functional.normalize(torch.randn(40000, 3, generator=gen), dim=-1) * r
    value = float(normal_smoothness(ExactSphere(r), pts, sigma, gen))
    assert value == pytest.approx(2 * sigma ** 2 / r ** 2, rel=0.03)
    # the "l1" norm: the mean length of the normal difference, E|tangential offset| / r, less the
    # Charbonnier epsilon (sqrt(d^2 + eps^2) - eps = d - eps + O(eps^2 / d))
    l1 = float(normal_smoothness(ExactSphere(r), pts, sigma, gen, norm="l1"))
    assert l1 == pytest.approx(math.sqrt(math.pi / 2) * sigma / r - NORMAL_L1_EPS, rel=0.03)

    class Plane(ExactSphere):
        def sdf_gradient(self, x, *, create_graph):
            return x[:, 2], torch.tensor([0.0, 0.0, 2.0]).expand(len(x), 3), x.new_zeros(len(x), 0)

    assert float(normal_smoothness(Plane(), pts, sigma, gen)) == pytest.approx(0.0, abs=1e-12)
    assert float(normal_smoothness(Plane(), pts, sigma, gen, norm="l1")) == pytest.approx(0.0, abs=1e-12)
    assert float(normal_smoothness(Plane(), pts[:0], sigma, gen)) == 0.0


def test_the_l1_normal_term_pays_least_for_a_sharp_crease_where_the_square_pays_most():
    """A 90-degree crease along y: normals tilted by +-45 deg, switching at x = 0 (sharp) or
    turning linearly over |x| < w (rounded). The square's cost falls as w grows; the length's
    cost rises (2 sin(angle / 2) is concave in the angle)."""

    class Crease(ExactSphere):
        def __init__(self, w):
            super().__init__()
            self.w = w

        def sdf_gradient(self, x, *, create_graph):
            t = torch.sign(x[:, 0]) if self.w == 0 else (x[:, 0] / self.w).clamp(-1.0, 1.0)
            phi = math.radians(45.0) * t
            g = torch.stack([-torch.sin(phi), torch.zeros_like(phi), torch.cos(phi)], -1)
            return x[:, 2], g, x.new_zeros(len(x), 0)

    gen = torch.Generator().manual_seed(0)
    pts = torch.zeros(100000, 3)
    pts[:, 0] = (torch.rand(100000, generator=gen) * 2 - 1) * 0.2
    cost = {norm: [float(normal_smoothness(Crease(w), pts, 0.02, torch.Generator().manual_seed(1), norm=norm))
                   for w in (0.0, 0.02, 0.08)] for norm in ("l2", "l1")}
    assert cost["l2"][0] > 1.5 * cost["l2"][1] > 1.5 * 1.5 * cost["l2"][2]
    assert cost["l1"][0] < 0.97 * cost["l1"][1] and cost["l1"][1] < cost["l1"][2]


def test_projected_points_land_on_the_plane_and_the_sphere_within_the_band():
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(4000, 3, generator=gen, dtype=torch.float64) * 2 - 1
    n = torch.tensor([0.6, 0.0, 0.8], dtype=torch.float64)
    plane = 2.0 * (x @ n - 0.1)                                    # not a distance (|grad| 2): a Newton step
    p = projected_points(x, plane, 2.0 * n.expand_as(x), 0.2)     # ... still lands on its zero set
    keep = plane.abs() < 0.2
    assert p.shape == (int(keep.sum()), 3) and 0 < len(p) < len(x)
    assert torch.allclose(p @ n, torch.full((len(p),), 0.1, dtype=torch.float64))
    assert torch.allclose(p - x[keep], (0.1 - x[keep] @ n)[:, None] * n)    # moved along the normal only
    r = x.norm(dim=-1)
    p = projected_points(x, r - 0.5, x / r[:, None], 0.1)          # the exact sphere: onto it
    assert torch.allclose(p.norm(dim=-1), torch.full((len(p),), 0.5, dtype=torch.float64))


def test_the_normal_term_also_takes_the_projected_random_points(tmp_path, monkeypatch):
    """With ``normal_smooth_band`` the normal term's points are the rays' surface points followed
    by the eikonal term's random box points within the band, projected onto the surface."""
    import ltcli.neus.trainer as trainer_mod

    seen = []
    monkeypatch.setattr(trainer_mod, "normal_smoothness", lambda field, pts, *a: seen.append(pts) or pts.sum() * 0.0)
    bank = RayBank.from_views(scene.views(4, 12))
    counts = {}
    for band in (0.0, 0.1):
        cfg = _tiny_cfg(1, normal_smooth_weight=0.01, eikonal_random_points=4096, normal_smooth_band=band)
        Trainer(cfg, bank, [], scene.WHITE, tmp_path / str(band), progress=False).train_step()
        counts[band] = len(seen[-1])
    extra = seen[-1][counts[0.0]:]                                 # the same rays: the same surface points first
    # the shell |r - 0.5| < 0.1 is 0.637 / 8 of the box [-1, 1]^3: about 326 of the 4096 points
    assert 260 < len(extra) < 390
    # the initial field is the sphere of radius 0.5: the points land on it
    assert torch.allclose(extra.norm(dim=-1), torch.full((len(extra),), 0.5), atol=1e-5)


def test_normal_smoothness_descent_smooths_a_noisy_grid_field():
    """A grid field holding voxel noise over the cone |x|: gradient steps on the term remove
    most of it (the term reaches the grid's tables through their analytic gradients)."""
    field = build_field(FieldConfig(kind="grid", sdf_resolutions=(16,), color_resolutions=(4,), init_radius=0.0))
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        field.sdf_levels[0].copy_(0.02 * torch.randn(field.sdf_levels[0].shape, generator=gen))
    pts = torch.rand(4000, 3, generator=gen) * 1.2 - 0.6
    before = float(normal_smoothness(field, pts, 0.05, torch.Generator().manual_seed(2)).detach())
    opt = torch.optim.Adam([field.sdf_levels[0]], lr=2e-3)
    for _ in range(50):
        opt.zero_grad()
        normal_smoothness(field, pts, 0.05, gen).backward()
        opt.step()
    after = float(normal_smoothness(field, pts, 0.05, torch.Generator().manual_seed(2)).detach())
    assert after < 0.5 * before


def test_facing_no_camera_is_the_back_side_of_every_camera():
    """On a sphere of radius 0.5 (normal = x / 0.5) a camera at c faces the point when
    n . (c - x) > 0: for c = (0, 0, 3) that is n_z > 1/6, for (3, 0, 0) n_x > 1/6."""
    gen = torch.Generator().manual_seed(0)
    n = torch.nn.functional.normalize(torch.randn(5000, 3, generator=gen, dtype=torch.float64), dim=-1)
    centres = torch.tensor([[0.0, 0.0, 3.0], [3.0, 0.0, 0.0]], dtype=torch.float64)
    hidden = facing_no_camera(0.5 * n, 7.0 * n, centres)                     # the gradient's length is irrelevant
    assert torch.equal(hidden, (n[:, 2] <= 1 / 6) & (n[:, 0] <= 1 / 6))
    # a camera at most 20 deg above the tangent plane does not count: cos(n, c - x) <= sin 20 deg,
    # with c - x = (0, 0, 3) - 0.5 n: n . (c - x) = 3 n_z - 0.5, |c - x|^2 = 9.25 - 3 n_z
    grazing = facing_no_camera(0.5 * n, n, centres[:1], 20.0)
    cos = (3 * n[:, 2] - 0.5) / torch.sqrt(9.25 - 3 * n[:, 2])
    assert torch.equal(grazing, cos <= math.sin(math.radians(20.0)))
    assert bool((grazing & ~facing_no_camera(0.5 * n, n, centres[:1])).any())   # it hides more


def test_camera_centres_are_the_distinct_ray_origins():
    bank = RayBank.from_views(scene.views(5, 8))                    # 5 pinhole cameras, 64 rays each
    want = torch.stack([torch.from_numpy(c.c2w[:3, 3]).float() for c in scene.cameras(5, 8)])
    got = camera_centres(bank.origins)
    assert got.shape == (5, 3) and torch.allclose(torch.sort(got, 0).values, torch.sort(want, 0).values, atol=1e-5)
    spread = torch.arange(3000.0)[:, None].expand(3000, 3)            # 3000 distinct origins
    assert torch.equal(camera_centres(spread, limit=4), spread[[0, 999, 1999, 2999]])


def test_hidden_area_is_the_area_of_the_sphere_no_camera_faces():
    """Exact SDF of a sphere of radius R = 0.5 in the box [-1, 1]^3, one camera at (0, 0, 3):
    the hidden part is n_z <= R / 3, a zone of area 2 pi R^2 (1 + 1/6) = 1.833; with no camera
    facing any of it (a camera inside the sphere, looking out: none) the whole 4 pi R^2."""
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(1_000_000, 3, generator=gen, dtype=torch.float64) * 2 - 1
    r = x.norm(dim=-1)
    sdf, grad = r - 0.5, x / r[:, None]
    zone = float(hidden_area(x, sdf, grad, torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64), 0.01, 8.0))
    assert zone == pytest.approx(2 * math.pi * 0.25 * (1 + 1 / 6), rel=0.02)
    whole = float(hidden_area(x, sdf, grad, torch.zeros(1, 3, dtype=torch.float64), 0.01, 8.0))
    assert whole == pytest.approx(math.pi, rel=0.02)
    steep = float(hidden_area(x, 3.0 * sdf, 3.0 * grad, torch.zeros(1, 3, dtype=torch.float64), 0.03, 8.0))
    assert steep == pytest.approx(whole, rel=0.02)                          # coarea: steepness does not count


def test_hidden_area_of_a_thin_slab_is_biased_low_unless_the_inner_kernel_is_narrow():
    """Exact SDF of the slab |z| <= T / 2 (T = 0.06) in the box [-1, 1]^3, one camera above it:
    its underside (area 4) faces no camera. The symmetric kernel of width 0.02 counts the inner
    level sets only down to the mid-plane: 4 Phi(T / (2 width)) = 3.733. A 0.004 inner width
    brings the estimate back to the area."""
    gen = torch.Generator().manual_seed(2)
    x = torch.rand(2_000_000, 3, generator=gen, dtype=torch.float64) * 2 - 1
    sdf = x[:, 2].abs() - 0.03
    grad = torch.zeros_like(x)
    grad[:, 2] = torch.sign(x[:, 2])
    cam = torch.tensor([[0.0, 0.0, 30.0]], dtype=torch.float64)
    phi = 0.5 * (1 + math.erf(1.5 / math.sqrt(2)))
    assert float(hidden_area(x, sdf, grad, cam, 0.02, 8.0)) == pytest.approx(4 * phi, rel=0.015)
    assert float(hidden_area(x, sdf, grad, cam, 0.02, 8.0, inner_width=0.004)) == pytest.approx(4.0, rel=0.015)


def test_hidden_area_descent_lifts_the_underside_and_keeps_the_seen_top():
    """A grid field holding the sphere of radius 0.5, one camera high above it: descent on the
    hidden area (with the eikonal term) raises the bottom pole (its SDF turns positive: the surface
    moved up) while the top pole, which the camera faces, stays on the surface."""
    field = build_field(FieldConfig(kind="grid", sdf_resolutions=(24,), color_resolutions=(4,), init_radius=0.5))
    centres = torch.tensor([[0.0, 0.0, 30.0]])
    gen = torch.Generator().manual_seed(3)
    opt = torch.optim.Adam([field.sdf_levels[0]], lr=2e-3)
    poles = torch.tensor([[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]])
    for _ in range(150):
        x = torch.rand(8192, 3, generator=gen) * 2 - 1
        sdf, g, _ = field.sdf_gradient(x, create_graph=True)
        loss = hidden_area(x, sdf, g, centres, 0.04, 8.0) + 0.1 * (g.norm(dim=-1) - 1).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    bottom, top = field.sdf_gradient(poles, create_graph=False)[0].detach()
    assert bottom > 0.03 and abs(float(top)) < 0.01


def test_near_far_box_is_the_slab_intersection():
    lo, hi = torch.tensor([-1.0, -0.5, -0.25]), torch.tensor([1.0, 0.5, 0.25])
    o = torch.tensor([[-3.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-3.0, 0.6, 0.0], [-3.0, -3.0, 0.0]])
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]), dim=-1)
    near, far = near_far_box(o, d, lo, hi)
    assert torch.allclose(near[:2], torch.tensor([2.0, 0.0])) and torch.allclose(far[:2], torch.tensor([4.0, 0.5]))
    assert far[2] <= near[2]                                                          # passes above the box
    s2 = math.sqrt(2.0)
    assert near[3] == pytest.approx(2.5 * s2) and far[3] == pytest.approx(3.5 * s2)   # enters at y = -0.5, leaves at 0.5


def test_occupancy_grid_keeps_exactly_the_cells_near_the_surface():
    occ = OccupancyGrid(torch.tensor([[-0.8] * 3, [0.8] * 3]), 16)
    frac = occ.update(ExactSphere(), 1000.0)
    r = occ.centers().norm(dim=-1)
    half_diag = 0.5 * math.sqrt(3) * 1.6 / 16
    assert bool((r[occ.occ] - 0.5).abs().le(1.5 * half_diag + 4e-3).all())           # nothing far from it
    assert bool(occ.occ[(r - 0.5).abs() <= half_diag].all())                          # every cell it crosses
    assert 0.05 < frac < 0.5
    assert occ.lookup(torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.9, 0.0, 0.0]])).tolist() == [True, False, False]
    prior = torch.zeros(16 ** 3, dtype=torch.bool)
    carved = OccupancyGrid(occ.aabb, 16, prior)
    carved.update(ExactSphere(), 1000.0)
    assert not bool(carved.occ.any())                                                # the prior bounds it


class DecodedSphere(ExactSphere):
    """The exact sphere with a position-dependent color through the decoder split: shading inputs
    are the point itself, decoded as ``0.5 + 0.4 sin(3 x)``; counts the decoder's points."""

    def __init__(self) -> None:
        super().__init__()
        self.decoded = 0

    def shading_inputs(self, x, normals, features):
        return x

    def decode_radiance(self, inputs, view_dirs):
        self.decoded += len(inputs)
        return 0.5 + 0.4 * torch.sin(3.0 * inputs)

    radiance = SurfaceField.radiance


class CountingSphere(DecodedSphere):
    """The decoded exact sphere; records the points of its gradient pass."""

    def __init__(self) -> None:
        super().__init__()
        self.graded: list[torch.Tensor] = []

    def sdf_gradient(self, x, *, create_graph):
        self.graded.append(x)
        return super().sdf_gradient(x, create_graph=create_graph)


@pytest.mark.parametrize("deferred", [False, True])
def test_the_gradient_band_evaluates_only_near_the_surface_and_keeps_the_analytic_render(deferred):
    o, d = _rays()
    bg = torch.tensor([1.0, 1.0, 1.0])
    s, k = 300.0, 10.0
    cfg = RenderConfig(64, 64, 4, bound_radius=1.0, deferred_shading=deferred)
    full_field, band_field = CountingSphere(), CountingSphere()
    full = render_rays(full_field, torch.tensor(s), o, d, bg, cfg)
    cfg.grad_band = k
    out = render_rays(band_field, torch.tensor(s), o, d, bg, cfg)
    pts = torch.cat(band_field.graded)
    assert 0 < len(pts) < len(torch.cat(full_field.graded)) / 3       # two missed rays of four: none
    # section mid-points within the band plus half a coarse section (2 / 64 / 2) of the sphere
    assert float((pts.norm(dim=-1) - 0.5).abs().max()) <= k / s + 1.0 / 64 + 1e-6
    t = _analytic_depth(o, d)
    hit = torch.isfinite(t)
    assert torch.allclose(out["weight_sum"][hit], torch.ones(2), atol=1e-3)
    assert torch.equal(out["weight_sum"][~hit], torch.zeros(2))     # no 1e-5 guard opacity off the band
    assert torch.equal(out["color"][~hit], bg.expand(2, 3))
    assert torch.allclose(out["depth"][hit], t[hit], atol=5e-3)
    # the samples off the band held the logistic tail (~4 exp(-10) of the peak) and the guard's 1e-5 each
    assert float((out["color"] - full["color"]).abs().max()) < 2e-3
    assert float((out["weight_sum"] - full["weight_sum"]).abs().max()) <= 128 * 1e-5 + 1e-6


class StretchedSphere(ExactSphere):
    """``(|x|^2 - r^2) / (2 r)``: the sphere's zero set with gradient ``x / r``, whose length (and
    eikonal residual) grows away from it."""

    def sdf_and_features(self, x):
        return (x.square().sum(-1) - self.r ** 2) / (2 * self.r), x.new_zeros(len(x), 0)

    def sdf_gradient(self, x, *, create_graph):
        return self.sdf_and_features(x)[0], x / self.r, x.new_zeros(len(x), 0)


def test_the_gradient_band_keeps_the_eikonal_mean_of_all_samples_through_its_random_share():
    o, d = _rays()
    bg, s = torch.ones(3), torch.tensor(300.0)
    cfg = RenderConfig(64, 64, 4, bound_radius=1.0)
    full = float(render_rays(StretchedSphere(), s, o, d, bg, cfg, create_graph=True)["eikonal"])
    cfg.grad_band, cfg.grad_band_eikonal = 10.0, 0.0
    band_only = float(render_rays(StretchedSphere(), s, o, d, bg, cfg, create_graph=True)["eikonal"])
    assert band_only < 0.1 * full                      # near the zero set |grad| ~ 1: the band alone is biased
    cfg.grad_band_eikonal = 0.25
    draws = torch.tensor([float(render_rays(StretchedSphere(), s, o, d, bg, cfg, create_graph=True,
                                            generator=torch.Generator().manual_seed(k))["eikonal"])
                          for k in range(200)])
    # a ratio estimate: unbiased to first order in 1 / samples; 4 standard errors
    assert float(draws.mean()) == pytest.approx(full, abs=4 * float(draws.std()) / 200 ** 0.5 + 0.01 * full)


@pytest.mark.parametrize("marched, min_weight", [(False, 0.0), (False, 1e-4), (True, 1e-4)])
def test_deferred_shading_decodes_once_per_ray_the_color_at_the_analytic_hit(marched, min_weight):
    o, d = _rays()
    bg = torch.tensor([1.0, 1.0, 1.0])
    occ = None
    if marched:
        occ = OccupancyGrid(torch.tensor([[-0.8] * 3, [0.8] * 3]), 16)
        occ.update(ExactSphere(), 1000.0)
    cfg = RenderConfig(64, 64, 4, bound_radius=1.0, occupancy_res=16 if marched else 0, march_samples=512,
                       min_shade_weight=min_weight)
    per_sample, deferred = DecodedSphere(), DecodedSphere()
    ref = render_rays(per_sample, torch.tensor(1000.0), o, d, bg, cfg, occupancy=occ)
    cfg.deferred_shading = True
    out = render_rays(deferred, torch.tensor(1000.0), o, d, bg, cfg, occupancy=occ)
    t = _analytic_depth(o, d)
    hit = torch.isfinite(t)
    # one decoder call per ray that has weight, against one per shaded sample
    assert deferred.decoded <= len(o) and per_sample.decoded > 4 * deferred.decoded
    truth = 0.5 + 0.4 * torch.sin(3.0 * (o[hit] + t[hit, None] * d[hit]))     # the color at the exact hit
    assert torch.allclose(out["color"][hit], truth, atol=2e-3)
    assert torch.allclose(out["color"], ref["color"], atol=2e-3)
    assert torch.allclose(out["color"][~hit], bg.expand(2, 3), atol=2e-3)
    assert torch.equal(out["weight_sum"], ref["weight_sum"]) and torch.equal(out["depth"], ref["depth"])


def test_marched_rendering_on_the_exact_sphere_gives_analytic_opacity_depth_and_background():
    field = ExactSphere()
    o, d = _rays()
    bg = torch.tensor([1.0, 1.0, 1.0])
    occ = OccupancyGrid(torch.tensor([[-0.8] * 3, [0.8] * 3]), 16)
    occ.update(field, 1000.0)
    cfg = RenderConfig(occupancy_res=16, march_samples=512)
    out = render_rays(field, torch.tensor(1000.0), o, d, bg, cfg, occupancy=occ)
    t = _analytic_depth(o, d)
    hit = torch.isfinite(t)
    assert torch.allclose(out["weight_sum"][hit], torch.ones(2), atol=1e-3)
    assert bool((out["weight_sum"][~hit] == 0).all()) and torch.equal(out["color"][~hit], bg.expand(2, 3))
    assert torch.allclose(out["depth"][hit], t[hit], atol=5e-3)
    assert torch.allclose(out["color"][hit], field.c.expand(2, 3), atol=1e-3)
    n_true = torch.nn.functional.normalize(o[hit] + t[hit, None] * d[hit], dim=-1)
    assert torch.allclose(out["normal"][hit], n_true, atol=1e-2)
    # skipping the samples behind the first surface changes nothing visible
    full = render_rays(field, torch.tensor(1000.0), o, d, bg, RenderConfig(occupancy_res=16, march_samples=512,
                                                                             min_transmittance=0.0), occupancy=occ)
    assert torch.allclose(full["color"], out["color"], atol=1e-3)


def test_sphere_traced_hits_are_the_analytic_intersections():
    o, d = _rays()
    h = render_hits(ExactSphere(), o, d, torch.zeros(3), max_steps=200, eps=1e-6)
    assert torch.allclose(h["color"][:2], ExactSphere().c.expand(2, 3)) and bool((h["color"][2:] == 0).all())
    t = _analytic_depth(o, d)
    assert h["hit"].tolist() == [True, True, False, False]
    assert torch.allclose(h["depth"][:2], t[:2], atol=1e-5)
    n_true = torch.nn.functional.normalize(o[:2] + t[:2, None] * d[:2], dim=-1)
    assert torch.allclose(h["normal"][:2], n_true, atol=1e-4)
    assert bool((h["depth"][2:] == 0).all())


def _tiny_cfg(iters: int, **kw) -> TrainConfig:
    cfg = preset("fast")
    cfg.iters, cfg.batch_rays, cfg.val_every, cfg.ckpt_every = iters, 128, 0, 0
    cfg.field = FieldConfig(kind="grid", sdf_resolutions=(12, 24), color_resolutions=(12,), decoder_width=16)
    cfg.render = RenderConfig(24, 24, 2)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def test_a_downscaled_validation_view_is_aliased_so_the_preset_validates_at_full_size():
    from stages.fit_surface import shrunk_view_rays

    cam = scene.cameras(1, 64)[0]
    rgb, a = scene.render(cam)
    rgba = np.concatenate([rgb, a[..., None]], -1)

    class SceneSphere(ExactSphere):                                                         # the scene's colors
        def radiance(self, x, normals, view_dirs, features):
            return 0.15 + 0.7 * (normals + 1) / 2

    model = NeuSModel(SceneSphere(scene.RADIUS), init_variance=0.8)                         # s = e^8
    cfg = RenderConfig(64, 64, 4)
    views = [shrunk_view_rays("v", cam, rgba, side) for side in (64, 32)]                  # as fit-surface validates
    full, half = (render_view(model, v, scene.WHITE, cfg, hits=False)["color"] for v in views)
    small = views[1].rgb.numpy()                                                            # the 2 x 2 block mean
    assert small.shape == (32, 32, 3)
    # the exact surface: one ray per pixel centre matches the full-size view; at half size the centre ray
    # misses what the block mean of four centres shows at the silhouette (measured 45.4 against 32.7 dB)
    assert psnr(full, rgb) > 42.0 and psnr(half, small) < psnr(full, rgb) - 8.0
    assert preset("fast").val_max_side >= 200          # the built-in scenes (128 px) and lego at 200 px: full size


def test_deferred_shading_trains_the_sphere_to_its_exact_render(tmp_path):
    torch.set_num_threads(1)
    cfg = _tiny_cfg(150)
    cfg.batch_rays = 256
    cfg.render.deferred_shading = True
    trainer = Trainer(cfg, RayBank.from_views(scene.views(12, 24)), [], scene.WHITE, tmp_path, progress=False)
    trainer.train()
    held_out = scene.views(2, 24, seed=7)
    for v in held_out:
        img = render_view(trainer.model, v, scene.WHITE, cfg.render, hits=False)["color"]
        # measured 33.2 / 30.9 dB (per-sample shading: 32.4 / 31.1; after 10 steps: 24.3 / 20.7)
        assert psnr(img, v.rgb.numpy()) > 28.0


@pytest.mark.parametrize("occupancy_res, sparse_from, deferred, s_final", [(0, 0, False, 0.0), (8, 0, False, 0.0),
                                                                          (0, 24, False, 0.0), (8, 0, True, 0.0),
                                                                          (0, 0, False, 1e4)])
def test_resume_continues_bit_for_bit(tmp_path, occupancy_res, sparse_from, deferred, s_final):
    torch.set_num_threads(1)
    vs = scene.views(4, 12)
    bank = RayBank.from_views(vs)
    cfg = _tiny_cfg(8, occ_every=2, occ_warmup=0.25, sharpness_final=s_final)    # 1e4: the floor holds s up
    cfg.render.occupancy_res = occupancy_res                       # hierarchical sampler / occupancy marching
    cfg.field.sparse_from = sparse_from                            # dense tables / the 24^3 level on RowAdam
    cfg.render.deferred_shading = deferred                         # radiance per sample / per ray
    full = Trainer(cfg, bank, [], scene.WHITE, tmp_path / "full", progress=False)
    full.train()
    part = Trainer(cfg, bank, [], scene.WHITE, tmp_path / "part", progress=False)
    r = part.train(max_steps=3)                                    # "killed" after 3 steps
    assert r.step == 3 and not r.finished
    resumed = Trainer(cfg, bank, [], scene.WHITE, tmp_path / "part", progress=False)
    resumed.load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    assert resumed.step == 3
    r = resumed.train()
    assert r.finished and r.step == 8
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(full.model.inv_s(), resumed.model.inv_s())
    if s_final:
        assert float(resumed.model.inv_s().detach()) == pytest.approx(s_final)    # the floor's final value
    strip = [{k: v for k, v in h.items() if k not in ("wall_s", "cpu_s")} for h in full.history]
    assert strip == [{k: v for k, v in h.items() if k not in ("wall_s", "cpu_s")} for h in resumed.history]


def test_training_draws_only_rays_that_cross_the_grid_box(tmp_path, monkeypatch):
    import ltcli.neus.trainer as trainer_mod

    drawn = []

    def spy(field, inv_s, origins, dirs, *args, **kw):
        drawn.append((origins, dirs))
        return render_rays(field, inv_s, origins, dirs, *args, **kw)

    monkeypatch.setattr(trainer_mod, "render_rays", spy)
    vs = scene.views(4, 12)
    bank = RayBank.from_views(vs)
    cfg = _tiny_cfg(1)
    cfg.field.aabb = ((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3))         # a box smaller than the views' footprint
    cfg.render.sample_in_box = True
    tr = Trainer(cfg, bank, [], scene.WHITE, tmp_path, progress=False)
    near, far = near_far_box(bank.origins, bank.dirs, torch.tensor([-0.3] * 3), torch.tensor([0.3] * 3))
    crossing = far > near
    assert 0 < int(crossing.sum()) < len(bank)
    assert torch.equal(tr.ray_pool, crossing.nonzero()[:, 0])
    tr.train_step()
    n, f = near_far_box(*drawn[0], torch.tensor([-0.3] * 3), torch.tensor([0.3] * 3))
    assert len(n) == cfg.batch_rays and bool((f > n).all())
    cfg.render.sample_in_box = False                               # the sphere chord: every ray may see the surface
    assert Trainer(cfg, bank, [], scene.WHITE, tmp_path, progress=False).ray_pool is None


def _half_black_bank_rendered_white(monkeypatch) -> RayBank:
    """A ray bank whose every other pixel lies outside the mask and is black (inside: white),
    with the trainer's renderer patched to return white everywhere: the color error is 1
    outside the mask and 0 inside."""
    import ltcli.neus.trainer as trainer_mod

    def white(*args, **kw):
        out = render_rays(*args, **kw)
        return {**out, "color": out["color"] * 0.0 + 1.0}

    monkeypatch.setattr(trainer_mod, "render_rays", white)
    bank = RayBank.from_views(scene.views(4, 12))
    outside = torch.arange(len(bank)) % 2 == 1
    bank.alpha[:] = (~outside).float()
    bank.rgb[:] = (~outside).float()[:, None]
    return bank


@pytest.mark.parametrize("loss_on, expected_db", [("mask", 120.0), ("all", 10 * math.log10(2.0))])
def test_reported_batch_psnr_covers_the_pixels_the_color_loss_covers(tmp_path, monkeypatch, loss_on, expected_db):
    bank = _half_black_bank_rendered_white(monkeypatch)
    tr = Trainer(_tiny_cfg(1, color_loss_on=loss_on), bank, [], scene.WHITE, tmp_path, progress=False)
    terms = tr.train_step()
    if loss_on == "all":                                           # mse = share of drawn black pixels, ~1/2
        assert terms["psnr"] == pytest.approx(expected_db, abs=1.5)
    else:                                                          # only the white, masked pixels count
        assert terms["psnr"] == pytest.approx(expected_db)


@pytest.mark.parametrize("weight", [0.0, 0.25, 1.0])
def test_the_color_loss_weighs_pixels_outside_the_masks_by_the_background_weight(tmp_path, monkeypatch, weight):
    bank = _half_black_bank_rendered_white(monkeypatch)
    tr = Trainer(_tiny_cfg(1, color_background_weight=weight), bank, [], scene.WHITE, tmp_path, progress=False)
    terms = tr.train_step()
    f = 10.0 ** (-terms["psnr"] / 10.0)                            # the batch's share of black (error 1) pixels
    assert 0.3 < f < 0.7
    assert terms["color"] == pytest.approx(weight * f / (1.0 - f + weight * f), rel=1e-4, abs=1e-6)
    with pytest.raises(LtraceError, match="color_background_weight"):
        Trainer(_tiny_cfg(1, color_background_weight=-0.5), bank, [], scene.WHITE, tmp_path, progress=False)


@pytest.mark.parametrize("loss_on", ["all", "mask"])
@pytest.mark.parametrize("score_masked", [True, False])
def test_validation_psnr_covers_the_pixels_scored_whatever_the_color_loss_covers(tmp_path, monkeypatch, loss_on,
                                                                                 score_masked):
    import ltcli.neus.trainer as trainer_mod

    view = scene.views(1, 12)[0]
    view.rgb[:] = 1.0
    view.rgb[view.alpha <= 0.5] = 0.0                              # a black backdrop outside the mask
    monkeypatch.setattr(trainer_mod, "render_view", lambda *a, **kw: {"color": np.ones((12, 12, 3), np.float32)})
    monkeypatch.setattr(trainer_mod, "save_validation_png", lambda *a: None)
    tr = Trainer(_tiny_cfg(1, color_loss_on=loss_on), RayBank.from_views([view]), [view], scene.WHITE, tmp_path,
                 progress=False, score_masked=score_masked)
    outside = float((view.alpha.numpy() <= 0.5).mean())            # white rendered on black: squared error 1
    assert 0.1 < outside < 0.9
    assert tr.validate() == (math.inf if score_masked else pytest.approx(-10.0 * math.log10(outside), abs=1e-4))


@pytest.mark.parametrize("masked", [False, True])
def test_color_norm_l2_descends_to_the_mean_and_l1_to_the_median(masked):
    """One color fitted by gradient descent to targets: the L2 loss must reach their (weighted)
    mean, the minimizer of the squared error PSNR scores, and the L1 loss their median; the L2
    gradient is proportional to each error, with the L1's mean magnitude (color_error_loss)."""
    from ltcli.neus.trainer import color_error_loss

    gen = torch.Generator().manual_seed(3)
    target = torch.rand(301, 3, generator=gen, dtype=torch.float64).square()     # skewed: mean != median
    weight = (torch.arange(301) % 2 == 0).double() if masked else None            # odd counts: one median
    kept = target if weight is None else target[weight > 0]
    want = {"l2": kept.mean(0), "l1": kept.median(0).values}
    for norm in ("l1", "l2"):
        c = torch.full((3,), 0.5, dtype=torch.float64, requires_grad=True)
        opt = torch.optim.Adam([c], lr=1e-2)
        for i in range(3000):
            for g in opt.param_groups:
                g["lr"] = 1e-2 * 0.998 ** i
            opt.zero_grad()
            color_error_loss((c - target).abs(), weight, norm).backward()
            opt.step()
        assert torch.allclose(c.detach(), want[norm], atol=2e-3), norm
    assert (want["l2"] - want["l1"]).abs().min() > 0.02                        # the two truths differ
    err = (torch.rand(50, 3, generator=gen, dtype=torch.float64) * 0.1).requires_grad_()
    color_error_loss(err, None, "l2").backward()
    assert torch.allclose(err.grad / err.detach(), err.grad[0, 0] / err[0, 0].detach())
    assert float(err.grad.abs().mean()) == pytest.approx(1.0 / err.numel())


@pytest.mark.parametrize("opaque", [0.99, 0.999])
def test_the_mask_loss_pulls_no_ray_past_its_opaque_level(opaque):
    """Binary cross-entropy -log(p) for covered rays (-log(1 - p) for background ones), with p
    clamped to [1e-3, opaque]: no gradient for rays more opaque than ``opaque``."""
    w = torch.tensor([0.5, 0.98, 0.995, 0.9995, 0.2], dtype=torch.float64, requires_grad=True)
    a = torch.tensor([1.0, 1.0, 1.0, 1.0, 0.0], dtype=torch.float64)
    loss = mask_loss(w, a, opaque)
    p = w.detach().clamp(1e-3, opaque)
    want = torch.cat([-torch.log(p[:4]), -torch.log(1 - p[4:])]).mean()
    assert float(loss.detach()) == pytest.approx(float(want), rel=1e-9)
    loss.backward()
    assert (w.grad != 0).tolist() == [True, True, 0.995 < opaque, False, True]


def test_the_mask_level_for_a_half_thickness_is_the_opacity_neus_renders_through_it():
    """A ray across a slab |z| < h meets an SDF minimum of -h; the renderer's opacity there is the
    level mask_opaque_level gives that half thickness, at normal and oblique incidence."""

    class Slab(ExactSphere):
        def __init__(self, h):
            super().__init__()
            self.h = h

        def sdf_and_features(self, x):
            return x[:, 2].abs() - self.h, x.new_zeros(len(x), 0)

        def sdf_gradient(self, x, *, create_graph):
            n = torch.zeros_like(x)
            n[:, 2] = torch.where(x[:, 2] >= 0, 1.0, -1.0)
            return x[:, 2].abs() - self.h, n, x.new_zeros(len(x), 0)

    s = 60.0
    o = torch.tensor([[0.0, 0.0, -0.8], [-0.4, 0.0, -0.7]])
    d = torch.nn.functional.normalize(-o, dim=-1)
    for h in (0.02, 0.05):
        out = render_rays(Slab(h), torch.tensor(s), o, d, torch.ones(3), RenderConfig(64, 64, 4, bound_radius=1.0))
        want = 1 / (1 + math.exp(-s * h))
        assert mask_opaque_level(s, h) == pytest.approx(want)
        # within the discrete estimator's error on the section holding the kink (+-0.005 with the sampling)
        assert torch.allclose(out["weight_sum"], torch.full((2,), want), atol=1e-2)
    assert mask_opaque_level(1e4, 0.1) == MAX_MASK_OPAQUE


def test_the_trainer_sets_the_mask_level_from_s_and_the_half_thickness(tmp_path, monkeypatch):
    import ltcli.neus.trainer as trainer_mod

    levels = []
    real = trainer_mod.mask_loss
    monkeypatch.setattr(trainer_mod, "mask_loss", lambda w, a, opaque: levels.append(opaque) or real(w, a, opaque))
    tr = Trainer(_tiny_cfg(1, mask_half_thickness=0.03), RayBank.from_views(scene.views(2, 8)), [], scene.WHITE,
                 tmp_path, progress=False)
    s = float(tr.model.inv_s().detach())
    tr.train_step()
    assert levels == [pytest.approx(mask_opaque_level(s, 0.03))] and levels[0] < 0.999


def test_the_hidden_area_term_without_its_sample_points_is_a_one_line_error(tmp_path):
    with pytest.raises(LtraceError, match="needs eikonal_random_points > 0"):
        Trainer(_tiny_cfg(1, hidden_area_weight=0.01, eikonal_random_points=0),
                RayBank.from_views(scene.views(1, 8)), [], scene.WHITE, tmp_path, progress=False)


@pytest.mark.parametrize("key, value", [("color_norm", "l3"), ("lr_decay", "linear"), ("smooth_final_ratio", 0.0),
                                        ("normal_smooth_band", -0.1), ("hidden_area_weight", -1.0),
                                        ("hidden_area_width", 0.0), ("hidden_area_grazing_deg", 90.0),
                                        ("sharpness_final", -1.0), ("sharpness_final", 10.0),
                                        ("smooth_order", 3), ("mask_opaque", 1.0),
                                        ("mask_half_thickness", -0.01), ("normal_smooth_norm", "l0"),
                                        ("hidden_area_inner_width", -0.01)])
def test_an_unknown_loss_norm_or_decay_or_an_out_of_range_smoothness_option_is_a_one_line_error(tmp_path, key, value):
    with pytest.raises(LtraceError, match=f"{key} must be"):
        Trainer(_tiny_cfg(1, **{key: value}), RayBank.from_views(scene.views(1, 8)), [], scene.WHITE, tmp_path,
                progress=False)


@pytest.mark.parametrize("val_every, vals, levels", [
    (0, [20.0, 19.99], 2),                 # worse at the second check: the 24^3 level stays off
    (0, [20.0, 20.01], 3),                 # any gain over min_delta_db (0) lets it in
    (3, [20.0, 19.9, 19.95, 25.0, 25.0], 2),   # the periodic validation at step 3 is no better either
    (3, [20.0, 20.5, 19.8, 25.0, 25.0], 3),    # a dip at the check, but step 3 beat the activation
])
def test_finer_levels_are_activated_only_while_validation_improves(tmp_path, monkeypatch, val_every, vals, levels):
    vs = scene.views(2, 8)
    cfg = _tiny_cfg(8, val_every=val_every)
    cfg.field.sdf_resolutions, cfg.field.coarse_to_fine = (6, 12, 24), 0.5     # levels due at steps 2 and 4
    tr = Trainer(cfg, RayBank.from_views(vs), vs[:1], scene.WHITE, tmp_path, progress=False)
    it = iter(vals)
    seen = []
    monkeypatch.setattr(tr, "validate", lambda: seen.append(tr.step) or next(it))
    tr.train()
    steps = [2, 4] if val_every == 0 else [2, 3, 4, 6, 8]   # before each activation, plus the periodic ones
    assert seen == steps
    assert int(tr.model.field.n_active) == levels
    assert [h["step"] for h in tr.history if "val_psnr" in h] == steps


def test_resume_refuses_a_checkpoint_of_another_configuration(tmp_path):
    vs = scene.views(2, 8)
    bank = RayBank.from_views(vs)
    Trainer(_tiny_cfg(2), bank, [], scene.WHITE, tmp_path, progress=False).train()
    other = Trainer(_tiny_cfg(2, seed=5), bank, [], scene.WHITE, tmp_path, progress=False)
    with pytest.raises(LtraceError, match="another configuration"):
        other.load_checkpoint(tmp_path / "checkpoint.pt")


def test_early_stop_on_a_validation_plateau(tmp_path):
    vs = scene.views(3, 8)
    cfg = _tiny_cfg(40, val_every=2, patience=2, min_delta_db=100.0)   # no validation can gain 100 dB
    tr = Trainer(cfg, RayBank.from_views(vs), vs[:1], scene.WHITE, tmp_path, progress=False)
    r = tr.train()
    assert r.early_stopped and r.step == 6                          # best at 2, stale at 4 and 6
    assert (tmp_path / "curve.png").exists() and (tmp_path / "val" / "step_000006.png").exists()


def test_config_round_trip():
    cfg = preset("paper")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.field.kind == "mlp" and cfg.iters == 150_000 and cfg.batch_rays == 1024 and cfg.lr == 5e-4
    with pytest.raises(LtraceError, match="unknown preset"):
        preset("turbo")


def test_visual_hull_box_contains_the_sphere_and_is_tight():
    from ltcli.neus.bounds import visual_hull_aabb

    cams = scene.cameras(12, 32)
    alphas = [scene.render(c)[1] for c in cams]
    lo, hi = visual_hull_aabb(cams, alphas, res=64, margin=0.0)
    assert all(lo_k <= -0.5 + 1e-6 for lo_k in lo) and all(hi_k >= 0.5 - 1e-6 for hi_k in hi)
    assert all(lo_k > -0.75 for lo_k in lo) and all(hi_k < 0.75 for hi_k in hi)
    ones = [np.ones_like(a) for a in alphas]
    assert visual_hull_aabb(cams, ones, res=16, margin=0.0) == ((-1.0,) * 3, (1.0,) * 3)


def test_visual_hull_signed_distance_approximates_the_sphere_and_refuses_uninformative_masks():
    """The hull of a sphere of radius 0.5 seen by 24 cameras is a slightly larger convex body:
    its signed distance is negative inside, positive outside, and within half a node spacing of
    |x| - 0.5 near the surface (a distance transform of the carved nodes, the method before the
    silhouette cones, was off by 0.58 of one); all-one masks carve nothing (None)."""
    from ltcli.neus.bounds import hull_signed_distance
    from ltcli.fields.grid import GridField

    cams = scene.cameras(24, 48)
    alphas = [scene.render(c)[1] for c in cams]
    field = GridField(torch.tensor([[-0.8] * 3, [0.8] * 3]), (8,), (8,), prior_resolution=33)
    nodes = field.prior_nodes().numpy().astype(np.float64)
    sdf = hull_signed_distance(cams, alphas, nodes, 33)
    true = np.linalg.norm(nodes, axis=1) - 0.5
    h = 1.6 / 32
    near = np.abs(true) < 0.1
    assert np.abs(sdf[near] - true[near]).max() < 0.5 * h
    assert (sdf[true < -0.15] < 0).all() and (sdf[true > 0.15] > 0).all()
    field.set_prior(torch.from_numpy(sdf))
    x = torch.from_numpy(nodes[near]).float()
    assert torch.allclose(field.sdf(x), torch.from_numpy(sdf[near]), atol=1e-5)   # the field is the prior
    assert hull_signed_distance(cams, [np.ones_like(a) for a in alphas], nodes, 33) is None


def _cube_alpha(cam, half: float) -> np.ndarray:
    """Exact silhouette (H, W) in {0, 1} of the cube [-half, half]^3 (one ray per pixel centre,
    the slab test)."""
    from ltcli.rays import camera_rays

    o, d = (torch.from_numpy(v) for v in camera_rays(cam, dtype=np.float64))
    near, far = near_far_box(o, d, torch.full((3,), -half, dtype=o.dtype), torch.full((3,), half, dtype=o.dtype))
    return (far > near).reshape(cam.height, cam.width).numpy().astype(np.float32)


def test_visual_hull_signed_distance_puts_a_cubes_faces_where_the_silhouettes_do():
    """A cube of half size 0.35 seen by 48 cameras: the prior field (the hull's signed distance
    at 33^3 nodes, trilinear) is zero at the face centres within a tenth of a node spacing, and
    rounds the edges by less than a third of one, unsmoothed: the zero level follows the
    silhouettes' edges. A distance transform of the carved nodes (the method before) puts the
    faces 0.5 node spacings off unsmoothed, and 0.2-0.3 off with the edges 0.9-1.2 inside after
    its one-node smoothing."""
    from ltcli.neus.bounds import hull_signed_distance
    from ltcli.fields.grid import GridField

    cams = scene.cameras(48, 64)
    field = GridField(torch.tensor([[-0.8] * 3, [0.8] * 3]), (8,), (8,), prior_resolution=33)
    nodes = field.prior_nodes().numpy().astype(np.float64)
    h = 1.6 / 32
    field.set_prior(torch.from_numpy(hull_signed_distance(cams, [_cube_alpha(c, 0.35) for c in cams], nodes, 33,
                                                          smooth=0.0)))
    faces = torch.tensor([[0.0, 0.35, 0.0], [0.1, 0.0, 0.35], [-0.35, 0.05, -0.1]])
    edges = torch.tensor([[0.0, 0.35, 0.35], [0.35, 0.35, 0.1], [0.2, -0.35, 0.35]])
    with torch.no_grad():
        assert field.sdf(faces).abs().max() < 0.1 * h
        assert field.sdf(edges).abs().max() < 0.33 * h


def test_silhouette_distance_is_the_signed_distance_to_an_antialiased_edge():
    """A straight edge box-filtered into a 40 x 40 alpha: at its antialiased pixels the signed
    distance is the coverage's offset, within 0.05 px of the edge's true distance; elsewhere
    within a pixel (distances to pixel centres), negative inside."""
    from ltcli.neus.bounds import silhouette_distance

    yy, xx = np.mgrid[0:40, 0:40] + 0.5
    n, c = np.array([np.cos(0.3), np.sin(0.3)]), 20.3
    off = (np.arange(16) + 0.5) / 16 - 0.5
    alpha = np.mean([(xx + dx) * n[0] + (yy + dy) * n[1] < c for dx in off for dy in off], axis=0)
    true = xx * n[0] + yy * n[1] - c
    d = silhouette_distance(alpha)
    edge = (alpha > 0.02) & (alpha < 0.98)
    assert edge.sum() > 40 and np.abs(d - true)[edge].max() < 0.05
    assert np.abs(d - true).max() < 1.0
    assert (np.sign(d) == np.sign(true))[np.abs(true) > 0.5].all()
