"""Trilinear interpolation in a dense grid, with its analytic spatial gradient.

The grid is a flat table (R^3, C) indexed ``(ix * R + iy) * R + iz`` over node positions
``u = i / (R - 1)`` of the unit cube. The value is gathered with ``index_select`` (its backward
is an index-add into the table), and the gradient of the interpolant w.r.t. ``u`` is a closed
form of the same 8 corner values, so it is differentiable w.r.t. the table with first-order
autograd only (no double backward, unlike ``grid_sample``).
"""

from __future__ import annotations

import torch


def corner_offsets(res: int, device: torch.device) -> torch.Tensor:
    """Flat-index offsets (8,) of the cell corners, ordered (dx, dy, dz) in binary 000..111."""
    d = torch.tensor([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)], device=device)
    return (d[:, 0] * res + d[:, 1]) * res + d[:, 2]


def trilerp(table: torch.Tensor, res: int, u: torch.Tensor, *, with_grad: bool
            ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Interpolate ``table`` (R^3, C) at ``u`` (N, 3) in the unit cube (clamped).

    Returns (values (N, C), d values / d u (N, C, 3) or None). Outside the cube the value is the
    clamped one and the gradient along a clamped axis is 0.
    """
    inside = (u >= 0.0) & (u <= 1.0)
    p = u.clamp(0.0, 1.0) * (res - 1)
    i0 = p.detach().floor().clamp(max=res - 2)
    f = p - i0
    i0 = i0.long()
    base = (i0[:, 0] * res + i0[:, 1]) * res + i0[:, 2]
    idx = base[:, None] + corner_offsets(res, u.device)[None, :]
    v = table.index_select(0, idx.reshape(-1)).view(-1, 2, 2, 2, table.shape[1])   # [N, dx, dy, dz, C]
    fx, fy, fz = (f[:, k, None] for k in range(3))
    vz = v[:, :, :, 0] * (1 - fz[:, None, None]) + v[:, :, :, 1] * fz[:, None, None]   # (N,2,2,C)
    vy = vz[:, :, 0] * (1 - fy[:, None]) + vz[:, :, 1] * fy[:, None]                    # (N,2,C)
    val = vy[:, 0] * (1 - fx) + vy[:, 1] * fx
    if not with_grad:
        return val, None
    g_x = vy[:, 1] - vy[:, 0]
    dy = vz[:, :, 1] - vz[:, :, 0]                                                      # (N,2,C)
    g_y = dy[:, 0] * (1 - fx) + dy[:, 1] * fx
    dz = v[:, :, :, 1] - v[:, :, :, 0]                                                  # (N,2,2,C)
    dzy = dz[:, :, 0] * (1 - fy[:, None]) + dz[:, :, 1] * fy[:, None]
    g_z = dzy[:, 0] * (1 - fx) + dzy[:, 1] * fx
    grad = torch.stack([g_x, g_y, g_z], dim=-1) * (res - 1) * inside[:, None, :].to(val.dtype)
    return val, grad
