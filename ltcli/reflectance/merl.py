"""MERL BRDF database ``.binary`` files (Matusik et al. 2003).

Format: a header of 3 little-endian int32 (n_theta_h, n_theta_d, n_phi_d) = (90, 90, 180) for
the real database, then 3 * n doubles (all of red, then green, then blue) with
n = n_theta_h * n_theta_d * n_phi_d, index = (i_h * n_theta_d + i_d) * n_phi_d + i_phi.
Stored values times the channel scales (1/1500, 1.15/1500, 1.66/1500) are linear RGB
reflectance in 1/sr; negative values mark bins with no measurement (below the horizon).

Bins (Rusinkiewicz coordinates, radians): theta_h non-linearly,
i_h = floor(sqrt(theta_h / (pi/2)) * n_theta_h); theta_d linearly, i_d = floor(theta_d / (pi/2)
* n_theta_d); phi_d over [0, pi) (reciprocity folds phi_d + pi onto phi_d),
i_phi = floor(phi_d / pi * n_phi_d). Other header sizes are accepted with the same mapping.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ltcli.errors import LtraceError

MERL_SHAPE = (90, 90, 180)
MERL_SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])


class MerlBRDF:
    """A tabulated isotropic BRDF: ``table`` (n_theta_h, n_theta_d, n_phi_d, 3) float32, 1/sr,
    linear RGB; ``valid`` (same first three dims) bool, False where the file had no data."""

    def __init__(self, table: np.ndarray, valid: np.ndarray, name: str = "") -> None:
        self.table, self.valid, self.name = table, valid, name

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.table.shape[:3])  # type: ignore[return-value]

    def bin_index(self, rusink: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(phi_d, theta_h, theta_d) (..., 3) -> integer bins (i_h, i_d, i_phi), each (...,)."""
        nh, nd, nphi = self.shape
        phi_d, theta_h, theta_d = rusink.unbind(-1)
        i_h = torch.floor(torch.sqrt((theta_h / (math.pi / 2)).clamp_min(0.0)) * nh)
        i_d = torch.floor(theta_d / (math.pi / 2) * nd)
        i_phi = torch.floor(torch.remainder(phi_d, math.pi) / math.pi * nphi)
        return (i_h.long().clamp(0, nh - 1), i_d.long().clamp(0, nd - 1), i_phi.long().clamp(0, nphi - 1))

    def lookup(self, rusink: torch.Tensor) -> torch.Tensor:
        """Nearest-bin RGB reflectance (..., 3), 1/sr, 0 where the bin has no data."""
        i_h, i_d, i_phi = self.bin_index(rusink)
        tbl = torch.as_tensor(np.where(self.valid[..., None], self.table, 0.0), dtype=rusink.dtype)
        return tbl[i_h, i_d, i_phi]

    def bin_centres(self) -> torch.Tensor:
        """Rusinkiewicz coordinates (n_theta_h, n_theta_d, n_phi_d, 3) of each bin's centre."""
        nh, nd, nphi = self.shape
        th = ((torch.arange(nh, dtype=torch.float64) + 0.5) / nh) ** 2 * (math.pi / 2)
        td = (torch.arange(nd, dtype=torch.float64) + 0.5) / nd * (math.pi / 2)
        pd = (torch.arange(nphi, dtype=torch.float64) + 0.5) / nphi * math.pi
        g_h, g_d, g_p = torch.meshgrid(th, td, pd, indexing="ij")
        return torch.stack([g_p, g_h, g_d], dim=-1)


def read_merl(path: str | Path) -> MerlBRDF:
    """Read a MERL ``.binary`` file; one-line LtraceError if it is not one."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise LtraceError(f"cannot read MERL BRDF {p}: {exc.strerror}") from None
    if len(raw) < 12:
        raise LtraceError(f"{p} is not a MERL .binary BRDF (file shorter than its 12-byte header)")
    dims = np.frombuffer(raw[:12], dtype="<i4")
    if (dims <= 0).any() or int(np.prod(dims.astype(np.int64))) > 10 * int(np.prod(MERL_SHAPE)):
        raise LtraceError(f"{p} is not a MERL .binary BRDF (header sizes {dims.tolist()})")
    n = int(np.prod(dims.astype(np.int64)))
    if len(raw) != 12 + 3 * n * 8:
        raise LtraceError(f"{p} is not a MERL .binary BRDF: header {dims.tolist()} needs "
                          f"{12 + 24 * n} bytes, file has {len(raw)}")
    vals = np.frombuffer(raw[12:], dtype="<f8").reshape(3, *dims.tolist())
    if not np.isfinite(vals).all():
        raise LtraceError(f"MERL BRDF {p} contains non-finite values")
    valid = (vals >= 0).all(axis=0)
    table = np.moveaxis(vals, 0, -1) * MERL_SCALE
    table = np.where(valid[..., None], table, 0.0).astype(np.float32)
    return MerlBRDF(table, valid, p.stem)


def read_merl_folder(folder: str | Path) -> list[MerlBRDF]:
    """Every ``*.binary`` in ``folder`` (sorted by name); LtraceError when there is none."""
    d = Path(folder)
    if not d.is_dir():
        raise LtraceError(f"MERL folder not found: {d}")
    files = sorted(d.glob("*.binary"))
    if not files:
        raise LtraceError(f"no MERL .binary files in {d}")
    return [read_merl(f) for f in files]
