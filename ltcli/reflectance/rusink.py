"""Rusinkiewicz (1998) half/difference coordinates (phi_d, theta_h, theta_d) of a direction pair.

Frames: every direction is a unit 3-vector; ``n`` is the shading normal in the same frame as
``wi`` (toward the light) and ``wo`` (toward the viewer). The tangent frame around ``n`` is
built by :func:`tangent_frame`; for an isotropic BRDF the choice of tangent does not matter.

Definition: h = normalize(wi + wo), theta_h = angle(n, h), phi_h = azimuth of h; the difference
vector d is wi rotated by -phi_h about n and then by -theta_h about the (rotated) binormal, i.e.
wi expressed in the frame (t_h, b_h, h) with t_h = R_z(phi_h) R_y(theta_h) x,
b_h = R_z(phi_h) y. theta_d = angle(h, wi) in [0, pi/2], phi_d = azimuth of d in [0, 2*pi).

An isotropic reciprocal BRDF depends on phi_d only through :func:`fold_phi_d` (isotropy:
phi_d -> -phi_d; reciprocity, wi <-> wo: phi_d -> phi_d + pi), which maps to [0, pi/2].
Angles in radians; tensors of any leading shape (...).
"""

from __future__ import annotations

import math

import torch

_EPS = 1e-12


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _safe_acos(c: torch.Tensor) -> torch.Tensor:
    # clamp strictly inside [-1, 1]: acos has an infinite derivative at the ends
    eps = 1e-7 if c.dtype == torch.float32 else 1e-12
    return torch.acos(c.clamp(-1.0 + eps, 1.0 - eps))


def tangent_frame(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Orthonormal tangent t and binormal b (each (..., 3)) with (t, b, n) right-handed.

    Branchless construction of Duff et al. 2017 ("Building an orthonormal basis, revisited"),
    continuous except on the half-plane where it switches sign (fine for isotropic BRDFs).
    """
    x, y, z = n.unbind(-1)
    sign = torch.where(z >= 0, torch.ones_like(z), -torch.ones_like(z))
    a = -1.0 / (sign + z)
    b = x * y * a
    t = torch.stack([1.0 + sign * x * x * a, sign * b, -sign * x], dim=-1)
    bn = torch.stack([b, sign + y * y * a, -y], dim=-1)
    return t, bn


def to_local(v: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Directions v (..., 3) -> coordinates in the frame (t, b, n) of :func:`tangent_frame`."""
    t, b = tangent_frame(n)
    return torch.stack([_dot(v, t), _dot(v, b), _dot(v, n)], dim=-1)


def rusinkiewicz(n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
    """(phi_d, theta_h, theta_d), (..., 3), radians; phi_d in [0, 2*pi).

    ``n``, ``wi``, ``wo``: unit vectors (..., 3) broadcastable against each other, one frame.
    """
    n, wi, wo = torch.broadcast_tensors(n, wi, wo)
    li = to_local(wi, n)
    lo = to_local(wo, n)
    h = li + lo
    h = h / h.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    theta_h = _safe_acos(h[..., 2])
    phi_h = torch.atan2(h[..., 1], h[..., 0])
    ct, st = torch.cos(theta_h), torch.sin(theta_h)
    cp, sp = torch.cos(phi_h), torch.sin(phi_h)
    t_h = torch.stack([ct * cp, ct * sp, -st], dim=-1)
    b_h = torch.stack([-sp, cp, torch.zeros_like(cp)], dim=-1)
    dx, dy, dz = _dot(li, t_h), _dot(li, b_h), _dot(li, h)
    theta_d = _safe_acos(dz)
    phi_d = torch.remainder(torch.atan2(dy, dx), 2.0 * math.pi)
    return torch.stack([phi_d, theta_h, theta_d], dim=-1)


def fold_phi_d(phi_d: torch.Tensor) -> torch.Tensor:
    """phi_d (any range) -> its class under isotropy and reciprocity, in [0, pi/2]."""
    p = torch.remainder(phi_d, math.pi)
    return torch.minimum(p, math.pi - p)


def rusinkiewicz_to_local(rusink: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(phi_d, theta_h, theta_d) (..., 3) -> (wi, wo) in the local frame n = +z, with phi_h = 0.

    The inverse of :func:`rusinkiewicz` for n = (0, 0, 1): h = (sin theta_h, 0, cos theta_h),
    wi = R_y(theta_h) d, wo = 2 (wi . h) h - wi. Directions can be below the horizon
    (theta_h + theta_d > pi/2); callers decide what a BRDF is there (normally 0).
    """
    phi_d, theta_h, theta_d = rusink.unbind(-1)
    sd = torch.sin(theta_d)
    d = torch.stack([sd * torch.cos(phi_d), sd * torch.sin(phi_d), torch.cos(theta_d)], dim=-1)
    ch, sh = torch.cos(theta_h), torch.sin(theta_h)
    # R_y(theta_h): x -> (c, 0, -s), z -> (s, 0, c)
    wi = torch.stack([ch * d[..., 0] + sh * d[..., 2], d[..., 1], -sh * d[..., 0] + ch * d[..., 2]], dim=-1)
    h = torch.stack([sh, torch.zeros_like(sh), ch], dim=-1)
    wo = 2.0 * _dot(wi, h)[..., None] * h - wi
    return wi, wo
