"""LPIPS plumbing: torchvision key names map onto the plain-torch backbones, heads load,
identical images give 0, absent weights give n/a with a reason (never a number).

The weights here are synthetic (random tensors with the published shapes), written to a temp
folder: they check the loader and the arithmetic, not LPIPS values."""

from pathlib import Path

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.metrics import lpips as lp

# torchvision's published feature shapes (alexnet-owt-7be5be79.pth / vgg16-397923af.pth); the
# real files also hold classifier.* (4096x9216 ...), stood in for by one small ignored tensor.
ALEX_SHAPES = {
    "features.0": (64, 3, 11, 11), "features.3": (192, 64, 5, 5), "features.6": (384, 192, 3, 3),
    "features.8": (256, 384, 3, 3), "features.10": (256, 256, 3, 3),
}
VGG_CONVS = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
VGG_CH = [(3, 64), (64, 64), (64, 128), (128, 128), (128, 256), (256, 256), (256, 256),
          (256, 512), (512, 512), (512, 512), (512, 512), (512, 512), (512, 512)]
HEAD_CH = {"alex": (64, 192, 384, 256, 256), "vgg": (64, 128, 256, 512, 512)}


def _backbone_state(net: str, g: torch.Generator) -> dict[str, torch.Tensor]:
    if net == "alex":
        shapes = ALEX_SHAPES | {"classifier.6": (10, 4)}
    else:
        shapes = {f"features.{i}": (co, ci, 3, 3) for i, (ci, co) in zip(VGG_CONVS, VGG_CH)} | {"classifier.0": (8, 4)}
    sd = {}
    for k, s in shapes.items():
        sd[f"{k}.weight"] = torch.randn(s, generator=g) * (2.0 / np.prod(s[1:])) ** 0.5
        sd[f"{k}.bias"] = torch.randn(s[0], generator=g) * 0.01
    return sd


def _write_weights(folder: Path, net: str, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    sd = _backbone_state(net, g)
    torch.save(sd, folder / lp.BACKBONE_FILES[net])
    heads = {f"lin{k}.model.1.weight": torch.rand((1, c, 1, 1), generator=g) for k, c in enumerate(HEAD_CH[net])}
    torch.save(heads, folder / lp.HEAD_FILES[net])
    return sd | heads


@pytest.fixture
def weights_dir(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("LTRACE_LPIPS_WEIGHTS", str(tmp_path))
    lp._load.cache_clear()
    yield tmp_path
    lp._load.cache_clear()


@pytest.mark.parametrize("net", ["alex", "vgg"])
def test_loader_maps_torchvision_keys(weights_dir: Path, net: str):
    sd = _write_weights(weights_dir, net)
    model, reason = lp.load_lpips(net, device="cpu")
    assert model is not None, reason
    for key, val in sd.items():
        if key.startswith("features."):
            idx, kind = key.split(".")[1:]
            assert torch.equal(getattr(model.features[int(idx)], kind), val), key
        elif key.startswith("lin"):
            assert torch.equal(model.lins[int(key[3])].weight, val), key
    n_convs = sum(isinstance(m, torch.nn.Conv2d) for m in model.features)
    assert n_convs == (5 if net == "alex" else 13)


def test_identical_images_zero_and_different_positive(weights_dir: Path):
    _write_weights(weights_dir, "alex")
    assert lp.lpips_available("alex") == (True, "")
    rng = np.random.default_rng(0)
    a = rng.random((64, 64, 3)).astype(np.float32)
    b = np.clip(a + 0.2 * rng.standard_normal(a.shape), 0, 1).astype(np.float32)
    assert lp.lpips_distance(a, a) == 0.0
    d = lp.lpips_distance(a, b)
    assert d > 0 and lp.lpips_distance(b, a) == pytest.approx(d, rel=1e-5)


def test_forward_matches_the_lpips_formula(weights_dir: Path):
    """One tap by hand: unit-normalize over channels, squared diff, 1x1 head, spatial mean."""
    _write_weights(weights_dir, "alex")
    model, _ = lp.load_lpips("alex", device="cpu")
    g = torch.Generator().manual_seed(3)
    x0, x1 = torch.rand((1, 3, 48, 48), generator=g) * 2 - 1, torch.rand((1, 3, 48, 48), generator=g) * 2 - 1
    h0, h1 = (x0 - model.shift) / model.scale, (x1 - model.shift) / model.scale
    expect = 0.0
    start = 0
    for end, lin in zip(model.taps, model.lins):
        for layer in model.features[start:end]:
            h0, h1 = layer(h0), layer(h1)
        start = end
        n0 = h0 / (h0.norm(dim=1, keepdim=True) + 1e-10)
        n1 = h1 / (h1.norm(dim=1, keepdim=True) + 1e-10)
        w = lin.weight.view(-1)
        expect += float(((n0 - n1) ** 2 * w.view(1, -1, 1, 1)).sum(1).mean())
    assert float(model(x0, x1)[0]) == pytest.approx(expect, rel=1e-5)


def test_absent_weights_give_na_with_reason(tmp_path: Path, monkeypatch):
    lp._load.cache_clear()
    monkeypatch.setenv("LTRACE_LPIPS_WEIGHTS", str(tmp_path))
    ok, reason = lp.lpips_available("alex")
    assert not ok and "alexnet-owt-7be5be79.pth" in reason and str(tmp_path) in reason
    with pytest.raises(LtraceError, match="n/a"):
        lp.lpips_distance(np.zeros((32, 32, 3)), np.zeros((32, 32, 3)))
    # no env var and an empty hub cache: same, naming the hub folder
    monkeypatch.delenv("LTRACE_LPIPS_WEIGHTS")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    ok, reason = lp.lpips_available("vgg")
    assert not ok and "vgg16-397923af.pth" in reason and "torch_home" in reason


def test_wrong_shapes_or_missing_head_give_reason(weights_dir: Path):
    sd = _write_weights(weights_dir, "alex")
    sd["features.3.weight"] = torch.zeros((10, 64, 5, 5))
    torch.save({k: v for k, v in sd.items() if k.startswith(("features", "classifier"))},
               weights_dir / lp.BACKBONE_FILES["alex"])
    ok, reason = lp.lpips_available("alex")
    assert not ok and "cannot load" in reason and "\n" not in reason
    lp._load.cache_clear()
    _write_weights(weights_dir, "alex")
    torch.save({"lin0.model.1.weight": torch.zeros((1, 64, 1, 1))}, weights_dir / lp.HEAD_FILES["alex"])
    ok, reason = lp.lpips_available("alex")
    assert not ok and "lin1" in reason
