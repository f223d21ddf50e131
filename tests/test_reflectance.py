"""Reflectance math against independent truths: rotation-matrix Rusinkiewicz coordinates,
normalization and energy integrals by quadrature, Snell/Fresnel closed forms, reciprocity,
and the Lambert shading integral under a constant environment."""

import math

import numpy as np
import pytest
import torch

from ltcli.lights import LightGrid
from ltcli.reflectance import lobes
from ltcli.reflectance.rusink import fold_phi_d, rusinkiewicz, rusinkiewicz_to_local
from ltcli.reflectance.shading import contributing_pairs, shade

D64 = torch.float64


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _random_config(rng: np.random.Generator, m: int):
    """Random normals and front-facing wi, wo (numpy, unit)."""
    n = _unit(rng.normal(size=(m, 3)))
    def front(v):
        v = _unit(v)
        return np.where((v * n).sum(-1, keepdims=True) < 0, v - 2 * (v * n).sum(-1, keepdims=True) * n, v)
    return n, front(rng.normal(size=(m, 3))), front(rng.normal(size=(m, 3)))


def _brute_rusink(n, wi, wo):
    """Rusinkiewicz's definition with explicit rotation matrices, per sample, own frame."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = _unit(helper - helper.dot(n) * n)
    b = np.cross(n, t)
    frame = np.stack([t, b, n])            # world -> local
    li, lo = frame @ wi, frame @ wo
    h = _unit(li + lo)
    th, ph = math.acos(np.clip(h[2], -1, 1)), math.atan2(h[1], h[0])
    rz = np.array([[math.cos(-ph), -math.sin(-ph), 0], [math.sin(-ph), math.cos(-ph), 0], [0, 0, 1]])
    ry = np.array([[math.cos(-th), 0, math.sin(-th)], [0, 1, 0], [-math.sin(-th), 0, math.cos(-th)]])
    d = ry @ rz @ li
    return math.atan2(d[1], d[0]) % (2 * math.pi), th, math.acos(np.clip(d[2], -1, 1))


def test_rusinkiewicz_matches_rotation_construction():
    rng = np.random.default_rng(1)
    n, wi, wo = _random_config(rng, 300)
    got = rusinkiewicz(*(torch.tensor(a, dtype=D64) for a in (n, wi, wo))).numpy()
    want = np.array([_brute_rusink(*args) for args in zip(n, wi, wo)])
    dphi = np.abs((got[:, 0] - want[:, 0] + math.pi) % (2 * math.pi) - math.pi)
    assert dphi.max() < 1e-6
    np.testing.assert_allclose(got[:, 1:], want[:, 1:], atol=1e-6)


def test_rusinkiewicz_roundtrip_and_swap():
    rng = np.random.default_rng(2)
    r = torch.tensor(np.stack([rng.uniform(0, 2 * math.pi, 500), rng.uniform(0.01, 1.5, 500),
                               rng.uniform(0.01, 1.5, 500)], -1), dtype=D64)
    wi, wo = rusinkiewicz_to_local(r)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=D64)
    back = rusinkiewicz(z, wi, wo)
    torch.testing.assert_close(back, r, atol=1e-7, rtol=0)
    swapped = rusinkiewicz(z, wo, wi)           # reciprocity: phi_d -> phi_d + pi
    torch.testing.assert_close(torch.remainder(swapped[:, 0] - r[:, 0], 2 * math.pi),
                               torch.full((500,), math.pi, dtype=D64), atol=1e-7, rtol=0)
    torch.testing.assert_close(fold_phi_d(swapped[:, 0]), fold_phi_d(r[:, 0]), atol=1e-7, rtol=0)


@pytest.mark.parametrize("alpha", [0.02, 0.1, 0.5, 1.0])
def test_ggx_distribution_is_normalized(alpha):
    from scipy.integrate import quad

    def integrand(theta):
        d = lobes.ggx_d(torch.tensor(math.cos(theta), dtype=D64), alpha).item()
        return 2 * math.pi * d * math.cos(theta) * math.sin(theta)

    val, _ = quad(integrand, 0, math.pi / 2, points=[alpha * 0.5, alpha, 2 * alpha], limit=400)
    assert val == pytest.approx(1.0, abs=1e-6)


def _ggx_directional_albedo(alpha, theta_o, f0=1.0, nt=1200, nph=256):
    """int f cos_i dw_i by quadrature over half vectors (dw_i = 4 (wo.h) dw_h)."""
    t = ((torch.arange(nt, dtype=D64) + 0.5) / nt) ** 2 * (math.pi / 2)
    dt = 2 * ((torch.arange(nt, dtype=D64) + 0.5) / nt) * (math.pi / 2) / nt
    p = (torch.arange(nph, dtype=D64) + 0.5) / nph * 2 * math.pi
    T, P = torch.meshgrid(t, p, indexing="ij")
    h = torch.stack([T.sin() * P.cos(), T.sin() * P.sin(), T.cos()], -1)
    wo = torch.tensor([math.sin(theta_o), 0.0, math.cos(theta_o)], dtype=D64)
    oh = (h * wo).sum(-1)
    wi = 2 * oh[..., None] * h - wo
    n = torch.tensor([0.0, 0.0, 1.0], dtype=D64)
    f = lobes.ggx(n, wi, wo, alpha, f0)
    dwh = T.sin() * dt[:, None] * (2 * math.pi / nph)
    return (torch.where(oh > 0, f * wi[..., 2].clamp_min(0) * 4 * oh * dwh, torch.zeros_like(f))).sum().item()


@pytest.mark.parametrize("alpha", [0.02, 0.1, 0.3, 1.0])
def test_ggx_white_furnace_energy_bound(alpha):
    # F = 1 (f0 = 1): the lobe loses energy only to masking/shadowing, never gains
    albedos = [_ggx_directional_albedo(alpha, th) for th in (0.0, 0.6, 1.2, 1.5)]
    assert max(albedos) <= 1.0 + 2e-3
    if alpha <= 0.1:   # near-smooth microfacets, normal view: almost all energy reflected
        assert albedos[0] >= 0.97


def test_dielectric_fresnel_matches_snell():
    eta = 1.5
    for ci in (1.0, 0.8, 0.5, 0.2, 0.05):
        st = math.sqrt(1 - ci * ci) / eta
        ct = math.sqrt(1 - st * st)
        rs = ((ci - eta * ct) / (ci + eta * ct)) ** 2
        rp = ((ct - eta * ci) / (ct + eta * ci)) ** 2
        got = lobes.fresnel_dielectric(torch.tensor(ci, dtype=D64), eta).item()
        assert got == pytest.approx(0.5 * (rs + rp), rel=1e-9)
    f0 = 0.04
    assert lobes.fresnel_dielectric(torch.tensor(1.0, dtype=D64), lobes.f0_to_eta(f0)).item() == pytest.approx(f0)
    assert lobes.fresnel_schlick(torch.tensor(1.0, dtype=D64), f0).item() == pytest.approx(f0)
    assert lobes.fresnel_schlick(torch.tensor(0.0, dtype=D64), f0).item() == pytest.approx(1.0)


def _hemisphere_albedo(f, theta_o, nt=800, nph=800):
    t = (torch.arange(nt, dtype=D64) + 0.5) / nt * math.pi / 2
    p = (torch.arange(nph, dtype=D64) + 0.5) / nph * 2 * math.pi
    T, P = torch.meshgrid(t, p, indexing="ij")
    wi = torch.stack([T.sin() * P.cos(), T.sin() * P.sin(), T.cos()], -1)
    wo = torch.tensor([math.sin(theta_o), 0.0, math.cos(theta_o)], dtype=D64)
    n = torch.tensor([0.0, 0.0, 1.0], dtype=D64)
    dw = T.sin() * (math.pi / 2 / nt) * (2 * math.pi / nph)
    return (f(n, wi, wo) * T.cos() * dw).sum().item()


@pytest.mark.parametrize("lobe", [lambda n, a, b: lobes.retro(n, a, b, 1.0, 4.0),
                                  lambda n, a, b: lobes.retro(n, a, b, 1.0, 64.0),
                                  lambda n, a, b: lobes.sheen(n, a, b, 1.0, 0.3),
                                  lambda n, a, b: lobes.sheen(n, a, b, 1.0, 1.0),
                                  lambda n, a, b: lobes.lambert(n, a, b, 1.0)])
def test_other_lobes_energy_bound(lobe):
    albedos = [_hemisphere_albedo(lobe, th) for th in (0.0, 0.7, 1.3, 1.55)]
    assert max(albedos) <= 1.0 + 1e-3
    assert min(albedos) > 0.0


def test_lambert_albedo_is_exact():
    assert _hemisphere_albedo(lambda n, a, b: lobes.lambert(n, a, b, 0.6), 0.4) == pytest.approx(0.6, rel=1e-5)


def test_all_lobes_reciprocal():
    rng = np.random.default_rng(3)
    n, wi, wo = (torch.tensor(a, dtype=D64) for a in _random_config(rng, 400))
    cases = [lambda a, b: lobes.ggx(n, a, b, 0.05, 0.04), lambda a, b: lobes.ggx(n, a, b, 0.7, 0.9),
             lambda a, b: lobes.ggx(n, a, b, 0.2, 0.04, fresnel="dielectric"),
             lambda a, b: lobes.retro(n, a, b, 0.5, 16.0), lambda a, b: lobes.sheen(n, a, b, 0.5, 0.5)]
    for f in cases:
        torch.testing.assert_close(f(wi, wo), f(wo, wi), rtol=1e-10, atol=1e-12)
    # below the horizon -> 0
    assert (lobes.ggx(n, -wi, wo, 0.3, 0.5) == 0).all()


def test_lambert_under_constant_light_through_shading_integral():
    """rho L exactly in the continuum; on the 16x32 grid the cosine is integrated by the
    midpoint rule per texel with exact solid angles. For n = +Z the horizon is a row boundary,
    so the grid sum has the closed form sum_i cos(theta_i) 2 pi (cos th0_i - cos th1_i) (rows
    above the horizon) -> equality to float precision. For any normal the deviation from rho L is
    the midpoint error (~ (pi/16)^2 / 24 relative, 0.5 % at +Z) plus the texels the horizon cuts;
    measured worst case < 0.6 % over random normals, so the stated tolerance is 1 %."""
    grid = LightGrid(16, 32)
    rho = torch.tensor([0.2, 0.5, 0.8], dtype=D64)
    c = 1.7
    light = torch.full((grid.n, 3), c, dtype=D64)
    rng = np.random.default_rng(4)
    normals = torch.tensor(_unit(np.concatenate([[[0, 0, 1.0]], rng.normal(size=(500, 3))])), dtype=D64)
    pairs = contributing_pairs(normals, None, grid)
    brdf = (rho / math.pi).expand(pairs.point.shape[0], 3)
    rad = shade(light, pairs, brdf)
    th = np.pi * np.arange(17) / 16
    closed = sum(math.cos(0.5 * (th[i] + th[i + 1])) * 2 * math.pi * (math.cos(th[i]) - math.cos(th[i + 1]))
                 for i in range(8))
    torch.testing.assert_close(rad[0], rho * c * closed / math.pi, rtol=1e-12, atol=0)
    rel = (rad / (rho * c) - 1).abs()
    assert rel.max().item() < 0.01
    # visibility scales the sum texel by texel: V = 0 everywhere -> black, V = 0.5 -> half
    vis = torch.full((normals.shape[0], grid.n), 0.5, dtype=D64)
    pairs_half = contributing_pairs(normals, vis, grid)
    torch.testing.assert_close(shade(light, pairs_half, (rho / math.pi).expand(pairs_half.point.shape[0], 3)),
                               0.5 * rad)
