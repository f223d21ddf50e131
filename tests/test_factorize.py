"""Factorization on the oracle scene (tests/factorize_oracle.py): exact geometry and visibility,
a known light, Lambertian albedo, radiance from the shading integral."""


import pytest
import torch

from factorize_oracle import oracle_samples, true_albedo
from ltcli.factorize.evaluate import light_correlation, light_support
from ltcli.factorize.light_init import (GAUGE_ALBEDO, GAUGE_QUANTILE, constant_light, implied_albedo,
                                        intrinsic_light)
from ltcli.factorize.losses import light_tv, linear_to_srgb_t
from ltcli.factorize.models import ALBEDO_MAX, ALBEDO_MIN, GGXSpec, LightParam
from ltcli.factorize.train import FactorizeConfig, fit, predict
from ltcli.io.images import linear_to_srgb
from ltcli.lights import LightGrid
from ltcli.metrics.image import align_per_channel, psnr
from single_thread import one_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

GRID = LightGrid(16, 32)


@pytest.fixture(scope="module")
def scene():
    return oracle_samples(GRID, n_sphere=2000, n_disk=1500)


def _psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return psnr(a[:, None].numpy(), b[:, None].numpy())


def test_known_light_recovers_albedo_exactly(scene):
    """With the light given (NeRFactor's gtlight variant) the problem is well posed: albedo
    must come back without any alignment; 300 steps x 512 rays reach ~55 dB (stated: >= 35)."""
    samples, light = scene
    res = fit(samples, GRID, FactorizeConfig(brdf="lambert", iters=300, rays=512), fixed_light=light)
    out = predict(res.model, samples)
    assert _psnr(out["albedo"], true_albedo(samples.points)) >= 35.0
    assert _psnr(out["rgb"], samples.rgb) >= 40.0
    torch.testing.assert_close(res.model.light().detach(), light)     # not optimized


def test_joint_factorization_recovers_albedo_and_light(scene):
    """Albedo and light together. Albedo x light is ambiguous up to a per-channel scale (hence
    the aligned PSNR) and, beyond it, up to what the smoothness prior rules out. The lambert
    default takes the light whose implied albedo is smoothest (``intrinsic_light``) and keeps
    it: with the paper's weights this scene gives ~38 dB aligned, light correlation ~0.98
    (measured; the old constant start with a moving light gave ~20 dB / 0.45 with these
    weights, ~37 dB / 0.65 with albedo smoothness 0.05 and jitter 0.05)."""
    samples, light = scene
    res = fit(samples, GRID, FactorizeConfig(brdf="lambert", iters=300, rays=512))
    out = predict(res.model, samples)
    truth = true_albedo(samples.points)
    al = align_per_channel([out["albedo"][:, None].numpy()], [truth[:, None].numpy()], [None])
    assert psnr(al.aligned[0], truth[:, None].numpy()) >= 33.0
    assert _psnr(out["rgb"], samples.rgb) >= 45.0
    learned = res.model.light().detach()
    assert (learned >= 0).all()
    assert light_correlation(learned, light, light_support(samples, GRID)) >= 0.9
    assert res.history["rgb"][-1] < 0.05 * res.history["rgb"][0]


def test_intrinsic_light_makes_the_implied_albedo_smooth(scene):
    """The intrinsic light alone (no network): its implied albedo pi rgb / E_L is ~38 dB from
    the truth after alignment against ~19 dB for the constant light (measured, seeds 0 and 1;
    the true light's is exact), its 99th percentile sits at the gauge value 0.7, and the
    lambert default keeps exactly this light while ggx starts constant and moves it."""
    samples, light = scene
    idx = torch.arange(len(samples))
    truth = true_albedo(samples.points)[:, None].numpy()

    def aligned(a: torch.Tensor) -> float:
        return psnr(align_per_channel([a[:, None].numpy()], [truth], [None]).aligned[0], truth)

    learned = intrinsic_light(samples, GRID)
    implied = implied_albedo(samples, GRID, learned, idx)
    assert aligned(implied) >= 33.0
    assert aligned(implied_albedo(samples, GRID, torch.full_like(light, constant_light(samples, GRID)), idx)) <= 25.0
    assert light_correlation(learned, light, light_support(samples, GRID)) >= 0.9
    torch.testing.assert_close(torch.quantile(implied, GAUGE_QUANTILE, dim=0), torch.full((3,), GAUGE_ALBEDO),
                               atol=0.02, rtol=0)
    kept = fit(samples, GRID, FactorizeConfig(brdf="lambert", iters=2, rays=64))
    torch.testing.assert_close(kept.model.light().detach(), learned)
    moved = fit(samples, GRID, FactorizeConfig(brdf="ggx", iters=2, rays=64))
    assert moved.model.light().detach().std(0).max() > 0      # left the constant start


def test_albedo_range_and_light_projection():
    from ltcli.factorize.models import AlbedoNet

    net = AlbedoNet()
    with torch.no_grad():
        net.net.mlp.head.bias.fill_(50.0)
    assert net(torch.zeros(4, 3)).max().item() == pytest.approx(ALBEDO_MAX)
    with torch.no_grad():
        net.net.mlp.head.bias.fill_(-50.0)
    assert net(torch.zeros(4, 3)).min().item() == pytest.approx(ALBEDO_MIN)
    lp = LightParam(8, 1.0)
    with torch.no_grad():
        lp.value[0] = -3.0
    lp.project()
    assert (lp() >= 0).all() and lp()[1, 0].item() == 1.0


def test_ggx_params_in_range_and_initialized():
    spec = GGXSpec(init_alpha=0.3, init_f0=0.04)
    p = spec.params(torch.zeros(5, 3))
    assert ((p[:, 0] >= 0.02) & (p[:, 0] <= 1.0)).all() and ((p[:, 1] >= 0) & (p[:, 1] <= 1)).all()
    # untrained net output near the head bias: close to the requested start
    assert abs(p[:, 1].mean().item() - 0.04) < 0.05


def test_srgb_twin_and_light_tv_closed_forms():
    x = torch.linspace(0, 1, 1001, dtype=torch.float64)
    torch.testing.assert_close(linear_to_srgb_t(x), torch.as_tensor(linear_to_srgb(x.numpy())))
    # TV of a light that is 1 in one texel and 0 elsewhere, away from the poles and seam:
    # 2 vertical + 2 horizontal neighbours differ by 1, per channel
    light = torch.zeros(GRID.n, 3)
    light[5 * GRID.w + 7] = 1.0
    assert light_tv(light, GRID.h, GRID.w).item() == pytest.approx(4 * 3)
    # a column-constant light has no vertical variation; a seam-crossing step counts twice
    light = torch.zeros(GRID.h, GRID.w, 3)
    light[:, : GRID.w // 2] = 1.0
    assert light_tv(light.view(-1, 3), GRID.h, GRID.w).item() == pytest.approx(2 * GRID.h * 3)


def test_specular_scene_needs_the_specular_model():
    """A GGX-coated oracle: the lambert model cannot re-render it, the ggx model can, and the
    recovered specular level is in the right range (alpha 0.2, f0 0.5)."""
    samples, light = oracle_samples(GRID, n_sphere=1000, n_disk=700, ggx=(0.2, 0.5))
    errs = {}
    for kind in ("lambert", "ggx"):
        res = fit(samples, GRID, FactorizeConfig(brdf=kind, iters=150, rays=512), fixed_light=light)
        out = predict(res.model, samples)
        errs[kind] = _psnr(out["rgb"], samples.rgb)
        if kind == "ggx":
            alpha, f0 = out["params"].mean(0).tolist()
            assert 0.1 < alpha < 0.4 and 0.3 < f0 < 0.7, (alpha, f0)
    assert errs["ggx"] > errs["lambert"] + 3.0, errs


@pytest.mark.parametrize("coat,expected", [(None, "lambert"), ((0.15, 0.6), "ggx")])
def test_auto_picks_the_cheapest_model_that_explains_the_scene(coat, expected):
    from ltcli.factorize.select import select_model

    samples, _ = oracle_samples(GRID, n_sphere=900, n_disk=600, seed=3, ggx=coat)
    g = torch.Generator().manual_seed(0)
    perm = torch.randperm(len(samples), generator=g)
    train, val = samples.subset(perm[150:]), samples.subset(perm[:150])
    cfg = FactorizeConfig(iters=120, rays=512, albedo_smooth=0.05, jitter_std=0.05)
    res, report = select_model(train, val, GRID, cfg)
    assert report["chosen"] == expected == res.model.kind, report
    assert set(report["val_error"]) <= {"lambert", "ggx"} and len(report["steps"]) >= 1
