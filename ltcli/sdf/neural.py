"""The fitted NeuS surface as an :class:`ltcli.sdf.base.SDF`, and its file on disk.

The surface artifact holds ``model.pt``: ``{"field_config": FieldConfig.to_dict(),
"field": state_dict, "inv_s": float, "lipschitz": float}``. ``lipschitz`` is the largest
|grad f| measured on a grid over the field's box at the end of training (at least 1), so tracers
that divide their steps by it never overshoot a surface of the fitted field.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ltcli.errors import LtraceError
from ltcli.fields import FieldConfig, SurfaceField, build_field
from ltcli.sdf.base import SDF

MODEL_FILE = "model.pt"


class NeuralSDF(SDF):
    """A :class:`SurfaceField` behind the SDF interface (no gradients kept; chunked evaluation).

    Points (N, 3) in the normalized frame, any float dtype; evaluated in float32 on the field's
    device and returned in the input's dtype and device."""

    def __init__(self, field: SurfaceField, lipschitz: float = 1.0, chunk: int = 1 << 16) -> None:
        self.field = field
        self.lipschitz = float(lipschitz)
        self.chunk = int(chunk)
        tensors = [*field.parameters(), *field.buffers()]
        self.device = tensors[0].device if tensors else torch.device("cpu")

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = []
        with torch.no_grad():
            for i in range(0, x.shape[0], self.chunk):
                out.append(self.field.sdf(x[i:i + self.chunk].to(self.device, torch.float32)))
        return torch.cat(out).to(x.device, x.dtype) if out else x.new_zeros(0)

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        out = []
        for i in range(0, x.shape[0], self.chunk):
            _, g, _ = self.field.sdf_gradient(x[i:i + self.chunk].to(self.device, torch.float32), create_graph=False)
            out.append(g.detach())
        return torch.cat(out).to(x.device, x.dtype) if out else x.new_zeros(0, 3)

    def radiance(self, x: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """Linear RGB (N, 3) seen along unit ``view_dirs`` (N, 3) (camera -> point) at ``x``."""
        out = []
        for i in range(0, x.shape[0], self.chunk):
            xi = x[i:i + self.chunk].to(self.device, torch.float32)
            _, g, feat = self.field.sdf_gradient(xi, create_graph=False)
            with torch.no_grad():
                out.append(self.field.radiance(xi, g, view_dirs[i:i + self.chunk].to(self.device, torch.float32), feat))
        return torch.cat(out).to(x.device) if out else x.new_zeros(0, 3)


def measure_lipschitz(field: SurfaceField, lo: torch.Tensor, hi: torch.Tensor, res: int = 48) -> float:
    """Largest |grad f| over a res^3 grid of cell centres in the box [lo, hi] (at least 1)."""
    t = (torch.arange(res, dtype=torch.float32) + 0.5) / res
    u = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    x = lo + (hi - lo) * u
    sdf = NeuralSDF(field)
    return max(1.0, float(sdf.gradient(x).norm(dim=-1).max()))


def save_surface_model(path: Path, cfg: FieldConfig, field: SurfaceField, inv_s: float, lipschitz: float) -> None:
    """Write ``model.pt`` (see module docstring) atomically."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"field_config": cfg.to_dict(), "field": field.state_dict(), "inv_s": float(inv_s),
                "lipschitz": float(lipschitz)}, tmp)
    tmp.replace(path)


def load_surface_model(path: Path, device: torch.device | str = "cpu") -> tuple[SurfaceField, dict]:
    """Read ``model.pt`` -> (field on ``device``, the file's other entries)."""
    if not Path(path).is_file():
        raise LtraceError(f"no fitted surface model at {path} (run 'ltrace fit-surface' first)")
    try:
        blob = torch.load(path, map_location=device, weights_only=False)
        field = build_field(FieldConfig.from_dict(blob["field_config"])).to(device)
        field.load_state_dict(blob["field"])
    except LtraceError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one user-facing error
        raise LtraceError(f"cannot read surface model {path}: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    return field, {k: v for k, v in blob.items() if k not in ("field", "field_config")}


def load_surface_sdf(artifact_dir: Path, device: torch.device | str = "cpu") -> NeuralSDF:
    """The fitted surface of a surface artifact folder as an :class:`SDF`."""
    field, extra = load_surface_model(Path(artifact_dir) / MODEL_FILE, device)
    return NeuralSDF(field, lipschitz=float(extra.get("lipschitz", 1.0)))
