"""Field configuration (a dataclass) and the factory that builds a :class:`SurfaceField`."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from ltcli.errors import LtraceError
from ltcli.fields.base import SurfaceField

FIELD_KINDS = ("mlp", "grid")


@dataclass
class FieldConfig:
    """Which field and its sizes. ``aabb`` is the grid box in the normalized frame (min, max)."""

    kind: str = "grid"
    # mlp (paper, supplementary §3.1)
    mlp_layers: int = 8
    mlp_width: int = 256
    mlp_freqs: int = 8
    mlp_skip: tuple[int, ...] = (4,)
    color_layers: int = 4
    color_width: int = 256
    # grid (fast CPU default)
    aabb: tuple[tuple[float, float, float], tuple[float, float, float]] = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    sdf_resolutions: tuple[int, ...] = (32, 64, 128)
    color_resolutions: tuple[int, ...] = (96,)   # feature grids, concatenated (coarse to fine)
    color_channels: int = 8
    decoder_width: int = 64
    decoder_layers: int = 2
    coarse_to_fine: float = 0.3
    prior_resolution: int = 0       # > 0: fixed prior grid (fit-surface sets it from the visual hull)
    sparse_from: int = 0            # tables of this resolution and finer: sparse row gradients, lazy Adam
    cubic_cells: bool = False       # levels shaped to the box (about R^3 nodes, cubic voxels; GridField)
    # shared
    n_freqs_view: int = 4
    init_radius: float = 0.5

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples as lists)."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "FieldConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        d = dict(d)
        if "color_resolution" in d and "color_resolutions" not in d:     # surfaces fitted before color levels
            d["color_resolutions"] = (d.pop("color_resolution"),)
        known = set(FieldConfig.__dataclass_fields__)
        bad = set(d) - known
        if bad:
            raise LtraceError(f"unknown field config keys: {sorted(bad)}")
        for k in ("mlp_skip", "sdf_resolutions", "color_resolutions"):
            if k in d:
                d[k] = tuple(d[k])
        if "aabb" in d:
            d["aabb"] = tuple(tuple(float(v) for v in row) for row in d["aabb"])
        return FieldConfig(**d)


def build_field(cfg: FieldConfig) -> SurfaceField:
    """Build the field ``cfg.kind`` (parameters initialized from torch's current RNG)."""
    if cfg.kind == "mlp":
        from ltcli.fields.mlp import MLPField
        return MLPField(cfg.mlp_layers, cfg.mlp_width, cfg.mlp_freqs, cfg.mlp_skip, cfg.init_radius,
                        cfg.color_layers, cfg.color_width, cfg.n_freqs_view)
    if cfg.kind == "grid":
        from ltcli.fields.grid import GridField
        lo, hi = torch.tensor(cfg.aabb[0]), torch.tensor(cfg.aabb[1])
        if not bool((hi > lo).all()):
            raise LtraceError(f"field aabb must have max > min on every axis, got {cfg.aabb}")
        return GridField(torch.stack([lo, hi]), cfg.sdf_resolutions, cfg.color_resolutions, cfg.color_channels,
                         cfg.decoder_width, cfg.decoder_layers, cfg.n_freqs_view, cfg.init_radius,
                         cfg.coarse_to_fine, cfg.prior_resolution, cfg.sparse_from, cfg.cubic_cells)
    raise LtraceError(f"unknown field kind '{cfg.kind}' (choose from {', '.join(FIELD_KINDS)})")
