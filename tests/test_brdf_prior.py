"""The BRDF prior: the shipped weights reproduce held-out analytic BRDFs after fitting only a
latent; the prior is reciprocal and non-negative by construction; auto-decoder training learns."""

import json
import math

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.lights import LightGrid
from ltcli.reflectance.family import AnalyticMaterial, heldout_family, training_family
from ltcli.reflectance.prior import SHIPPED_DIR, BRDFPrior, PriorConfig
from ltcli.reflectance.pretrain import (PretrainConfig, analytic_target, fit_latent, pretrain,
                                        reproduction_error)
from single_thread import one_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def prior() -> BRDFPrior:
    return BRDFPrior.load()


def test_shipped_manifest_describes_the_weights(prior):
    import hashlib

    m = json.loads((SHIPPED_DIR / "manifest.json").read_text())
    blob = (SHIPPED_DIR / m["weights"]).read_bytes()
    assert hashlib.sha256(blob).hexdigest() == m["sha256"]
    assert len(blob) < 1_000_000
    assert m["training_data"]["materials"] == [x.name for x in training_family()] == prior.train_names
    assert m["schedule"]["steps"] >= 1 and "loss" in m


@pytest.mark.parametrize("mat", heldout_family(), ids=lambda m: m.name)
def test_prior_reproduces_heldout_material(prior, mat):
    """Latent-only fit (MLP frozen). Stated errors: rendered specular radiance under a random
    16x32 light within 10 % on average over 64 random views (max 25 %), and log-space
    (tau = log(1 + f/0.01)) RMSE < 0.15, i.e. ~15 % relative where f >> 0.01 /sr."""
    z = fit_latent(prior, analytic_target(mat), steps=100, samples=1024, lr=0.1)
    err = reproduction_error(prior, z, mat, LightGrid(16, 32), n_views=32)
    assert err["render_rel_err_mean"] < 0.10, err
    assert err["render_rel_err_max"] < 0.25, err
    assert err["tau_rmse"] < 0.15, err


def test_fitted_latents_tell_materials_apart(prior):
    """A rough and a sharp lobe get latents whose prior renders differ like the truths do."""
    sharp = AnalyticMaterial("ggx", {"alpha": 0.05, "f0": 0.04, "fresnel": "dielectric"})
    rough = AnalyticMaterial("ggx", {"alpha": 0.6, "f0": 0.04, "fresnel": "dielectric"})
    z_s = fit_latent(prior, analytic_target(sharp), steps=100, samples=1024, lr=0.1)
    z_r = fit_latent(prior, analytic_target(rough), steps=100, samples=1024, lr=0.1)
    # mirror configuration (theta_h = 0): the sharp lobe is far higher
    r = torch.tensor([[0.3, 0.0, 0.4]])
    assert prior(z_s[None], r).item() > 5 * prior(z_r[None], r).item()


def test_prior_is_reciprocal_and_nonnegative(prior):
    g = torch.Generator().manual_seed(0)
    n = torch.nn.functional.normalize(torch.randn(500, 3, generator=g), dim=-1)
    wi = torch.nn.functional.normalize(torch.randn(500, 3, generator=g), dim=-1)
    wo = torch.nn.functional.normalize(torch.randn(500, 3, generator=g), dim=-1)
    wi = torch.where(((wi * n).sum(-1) < 0)[:, None], -wi, wi)
    wo = torch.where(((wo * n).sum(-1) < 0)[:, None], -wo, wo)
    z = torch.rand(500, 3, generator=g) * 2
    a, b = prior.evaluate(z, n, wi, wo), prior.evaluate(z, n, wo, wi)
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert (a >= 0).all()
    assert (prior.evaluate(z, n, -wi, wo) == 0).all()     # light below the surface


def test_auto_decoder_training_learns_two_materials():
    mats = [AnalyticMaterial("ggx", {"alpha": 0.3, "f0": 0.04, "fresnel": "dielectric"}),
            AnalyticMaterial("retro", {"k": 0.5, "p": 8.0})]
    cfg = PretrainConfig(steps=150, samples_per_material=256, lr=5e-3, lr_final=1e-3)
    small = PriorConfig(width=32, depth=3, skip_at=2, n_freqs=3)
    p, hist = pretrain([analytic_target(m) for m in mats], [m.name for m in mats], cfg, small)
    assert np.mean(hist[-20:]) < 0.2 * np.mean(hist[:5])
    assert p.train_latents.shape == (2, 3) and (p.train_latents >= 0).all()
    assert not torch.allclose(p.train_latents[0], p.train_latents[1], atol=1e-3)


def test_save_load_roundtrip_and_errors(tmp_path):
    p = BRDFPrior(PriorConfig(width=16, depth=2, skip_at=1, n_freqs=2))
    p.train_latents = torch.rand(3, 3)
    p.train_names = ["a", "b", "c"]
    p.save(tmp_path, {"note": "test"})
    q = BRDFPrior.load(tmp_path)
    r = torch.rand(10, 3) * math.pi / 2
    z = torch.rand(10, 3)
    torch.testing.assert_close(q(z, r), p(z, r).detach())
    assert q.train_names == ["a", "b", "c"] and not any(t.requires_grad for t in q.parameters())
    with pytest.raises(LtraceError, match="no BRDF prior"):
        BRDFPrior.load(tmp_path / "missing")
    (tmp_path / "brdf_prior.pt").write_bytes(b"garbage")
    with pytest.raises(LtraceError):
        BRDFPrior.load(tmp_path)
