"""LPIPS (Zhang et al. 2018, "The Unreasonable Effectiveness of Deep Features as a Perceptual
Metric", v0.1) with AlexNet or VGG16 features, in plain torch (no torchvision, no ``lpips``
package: neither imports with the CPU torch here).

Weights are never downloaded and never random: they are read from local files, and when a file
is missing ``lpips_available`` returns ``(False, reason)`` and callers report "n/a (reason)".

Files (``net`` = "alex" or "vgg"):

- backbone: the torchvision ImageNet state dict, ``alexnet-owt-7be5be79.pth`` or
  ``vgg16-397923af.pth`` (keys ``features.N.weight`` / ``features.N.bias``; the classifier is
  ignored);
- linear heads: the ``lpips`` package's ``weights/v0.1/alex.pth`` or ``vgg.pth`` (keys
  ``lin0.model.1.weight`` .. ``lin4.model.1.weight``, shape (1, C_k, 1, 1)).

Searched in ``$LTRACE_LPIPS_WEIGHTS`` (a folder holding both) when set; otherwise backbones in
the torch hub cache (``torch.hub.get_dir()/checkpoints``, ``~/.cache/torch/hub/checkpoints``)
and heads there or in an installed ``lpips`` package's ``weights/v0.1``.

The distance: images clipped to [0, 1] and sRGB-encoded (``image.eval_encode``, as PSNR/SSIM),
mapped to [-1, 1], shifted/scaled by the LPIPS ImageNet constants; at the 5 ReLU taps the
features are unit-normalized over channels (eps 1e-10), squared differences weighted by the
1x1 linear heads, averaged over space, summed over taps. Computed on the whole composited
image (background pixels are identical in both and contribute ~0). Runs on CUDA when present.
"""

from __future__ import annotations

import importlib.util
import os
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ltcli.errors import LtraceError
from ltcli.metrics.image import eval_encode

BACKBONE_FILES = {"alex": "alexnet-owt-7be5be79.pth", "vgg": "vgg16-397923af.pth"}
HEAD_FILES = {"alex": "alex.pth", "vgg": "vgg.pth"}
_SHIFT = (-0.030, -0.088, -0.188)
_SCALE = (0.458, 0.448, 0.450)
_EPS = 1e-10


def _alexnet_features() -> tuple[nn.Sequential, tuple[int, ...], tuple[int, ...]]:
    """torchvision AlexNet ``features`` (same indices), the tap ends and channel counts."""
    f = nn.Sequential(
        nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(), nn.MaxPool2d(3, 2),
        nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(), nn.MaxPool2d(3, 2),
        nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(),
        nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(),
        nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(),
    )
    return f, (2, 5, 8, 10, 12), (64, 192, 384, 256, 256)


def _vgg16_features() -> tuple[nn.Sequential, tuple[int, ...], tuple[int, ...]]:
    """torchvision VGG16 ``features`` up to relu5_3 (same indices), tap ends, channels."""
    layers: list[nn.Module] = []
    c_in = 3
    for block, (c, n) in enumerate([(64, 2), (128, 2), (256, 3), (512, 3), (512, 3)]):
        if block:
            layers.append(nn.MaxPool2d(2, 2))
        for _ in range(n):
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU()]
            c_in = c
    return nn.Sequential(*layers), (4, 9, 16, 23, 30), (64, 128, 256, 512, 512)


class LPIPS(nn.Module):
    """LPIPS network; ``forward(x0, x1)`` takes (N, 3, H, W) in [-1, 1], returns (N,) distances."""

    def __init__(self, net: str = "alex"):
        super().__init__()
        if net not in BACKBONE_FILES:
            raise LtraceError(f"LPIPS backbone must be one of {', '.join(BACKBONE_FILES)}, got {net!r}")
        self.net = net
        self.features, self.taps, channels = _alexnet_features() if net == "alex" else _vgg16_features()
        self.lins = nn.ModuleList(nn.Conv2d(c, 1, 1, bias=False) for c in channels)
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1))
        self.requires_grad_(False)
        self.eval()

    def load_backbone(self, state: dict[str, torch.Tensor]) -> None:
        """Load a torchvision-style state dict (``features.*`` keys; others ignored)."""
        feats = {k[len("features."):]: v for k, v in state.items() if k.startswith("features.")}
        feats = {k: v for k, v in feats.items() if int(k.split(".")[0]) < len(self.features)}
        self.features.load_state_dict(feats, strict=True)

    def load_heads(self, state: dict[str, torch.Tensor]) -> None:
        """Load lpips head weights (``lin{k}.model.1.weight``, or ``.model.0.`` without dropout)."""
        for k, lin in enumerate(self.lins):
            key = next((f"lin{k}.model.{i}.weight" for i in (1, 0) if f"lin{k}.model.{i}.weight" in state), None)
            if key is None:
                raise KeyError(f"lin{k}.model.1.weight")
            lin.load_state_dict({"weight": state[key]}, strict=True)

    def forward(self, x0: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
        h0, h1 = (x0 - self.shift) / self.scale, (x1 - self.shift) / self.scale
        total = torch.zeros(x0.shape[0], device=x0.device, dtype=x0.dtype)
        start = 0
        for end, lin in zip(self.taps, self.lins):
            for layer in self.features[start:end]:
                h0, h1 = layer(h0), layer(h1)
            start = end
            n0 = h0 / (torch.sqrt((h0 * h0).sum(1, keepdim=True)) + _EPS)
            n1 = h1 / (torch.sqrt((h1 * h1).sum(1, keepdim=True)) + _EPS)
            total = total + lin((n0 - n1) ** 2).mean(dim=(1, 2, 3))
        return total


def _search_dirs() -> tuple[list[Path], list[Path]]:
    """(backbone folders, head folders) in search order."""
    env = os.environ.get("LTRACE_LPIPS_WEIGHTS")
    if env:
        return [Path(env)], [Path(env)]
    hub = Path(torch.hub.get_dir()) / "checkpoints"
    heads = [hub]
    spec = importlib.util.find_spec("lpips")
    if spec is not None and spec.submodule_search_locations:
        heads.append(Path(list(spec.submodule_search_locations)[0]) / "weights" / "v0.1")
    return [hub], heads


def _find(name: str, dirs: list[Path]) -> Path | None:
    return next((d / name for d in dirs if (d / name).is_file()), None)


@lru_cache(maxsize=4)
def _load(net: str, backbone: Path, head: Path, device: str) -> LPIPS:
    model = LPIPS(net)
    model.load_backbone(torch.load(backbone, map_location="cpu", weights_only=True))
    model.load_heads(torch.load(head, map_location="cpu", weights_only=True))
    return model.to(device)


def _default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def load_lpips(net: str = "alex", device: str | None = None) -> tuple[LPIPS | None, str]:
    """(model, "") when the weights load, else (None, one-line reason)."""
    if net not in BACKBONE_FILES:
        return None, f"unknown LPIPS backbone {net!r} (alex, vgg)"
    bdirs, hdirs = _search_dirs()
    backbone, head = _find(BACKBONE_FILES[net], bdirs), _find(HEAD_FILES[net], hdirs)
    if backbone is None:
        return None, f"no {BACKBONE_FILES[net]} in {', '.join(map(str, bdirs))} (set LTRACE_LPIPS_WEIGHTS)"
    if head is None:
        return None, f"no LPIPS head {HEAD_FILES[net]} in {', '.join(map(str, hdirs))} (set LTRACE_LPIPS_WEIGHTS)"
    try:
        return _load(net, backbone, head, device or _default_device()), ""
    except (RuntimeError, KeyError, ValueError, OSError, EOFError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return None, f"cannot load LPIPS weights ({backbone.name}, {head.name}): {type(e).__name__}: {msg[:200]}"


def lpips_available(net: str = "alex") -> tuple[bool, str]:
    """(True, "") when LPIPS-``net`` weights are found and load, else (False, reason)."""
    model, reason = load_lpips(net)
    return model is not None, reason


def lpips_distance(pred: np.ndarray, gt: np.ndarray, net: str = "alex", device: str | None = None) -> float:
    """LPIPS between two linear (H, W, 3) images (lower is better). LtraceError when unavailable."""
    model, reason = load_lpips(net, device)
    if model is None:
        raise LtraceError(f"LPIPS n/a: {reason}")
    a, b = np.asarray(pred), np.asarray(gt)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise LtraceError(f"LPIPS needs two (H,W,3) images of one shape, got {a.shape} and {b.shape}")
    dev = next(model.parameters()).device

    def prep(x: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(eval_encode(x).astype(np.float32)).permute(2, 0, 1)[None]
        return (t * 2.0 - 1.0).to(dev)

    with torch.no_grad():
        return float(model(prep(a), prep(b))[0])
