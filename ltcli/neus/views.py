"""Ray containers for training and chunked full-image rendering."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ltcli.cameras import Camera
from ltcli.neus.hitpoints import render_hits
from ltcli.neus.model import NeuSModel
from ltcli.neus.renderer import RenderConfig, render_rays
from ltcli.rays import camera_rays


@dataclass
class RayBank:
    """All training rays: origins (M, 3), unit dirs (M, 3) world frame, rgb (M, 3) linear, alpha (M,)."""

    origins: torch.Tensor
    dirs: torch.Tensor
    rgb: torch.Tensor
    alpha: torch.Tensor

    @staticmethod
    def from_views(views: list["ViewRays"]) -> "RayBank":
        """Concatenate the rays of several views."""
        return RayBank(torch.cat([v.origins for v in views]), torch.cat([v.dirs for v in views]),
                       torch.cat([v.rgb.reshape(-1, 3) for v in views]), torch.cat([v.alpha.reshape(-1) for v in views]))

    def __len__(self) -> int:
        return self.origins.shape[0]


@dataclass
class ViewRays:
    """One image's rays, row-major: origins/dirs (H*W, 3); rgb (H, W, 3) linear; alpha (H, W)."""

    name: str
    height: int
    width: int
    origins: torch.Tensor
    dirs: torch.Tensor
    rgb: torch.Tensor
    alpha: torch.Tensor

    @staticmethod
    def from_camera(name: str, cam: Camera, rgb: np.ndarray, alpha: np.ndarray) -> "ViewRays":
        """Rays of every pixel centre of ``cam`` (``rgb`` (H, W, 3), ``alpha`` (H, W) at its size)."""
        o, d = camera_rays(cam)
        return ViewRays(name, cam.height, cam.width, torch.from_numpy(np.ascontiguousarray(o)),
                        torch.from_numpy(d), torch.from_numpy(np.ascontiguousarray(rgb, np.float32)),
                        torch.from_numpy(np.ascontiguousarray(alpha, np.float32)))


def render_view(model: NeuSModel, view: ViewRays, background: torch.Tensor, cfg: RenderConfig, *,
                chunk: int = 2048, hits: bool = True) -> dict[str, np.ndarray]:
    """Render a whole view in chunks of rays (memory bounded), no gradients kept.

    Returns (H, W, ...) float32 arrays: ``color`` (volume rendering), ``opacity``; with ``hits``
    also the sphere-traced ``hit_normal`` (unit, world frame), ``hit_depth`` (0 where missed),
    ``hit_mask``."""
    keys = ["color", "opacity"] + (["hit_normal", "hit_depth", "hit_mask"] if hits else [])
    out: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    inv_s = model.inv_s().detach()
    for i in range(0, view.origins.shape[0], chunk):
        o, d = view.origins[i:i + chunk], view.dirs[i:i + chunk]
        r = render_rays(model.field, inv_s, o, d, background, cfg, occupancy=model.occupancy)
        out["color"].append(r["color"].detach())
        out["opacity"].append(r["weight_sum"].detach())
        if hits:
            h = render_hits(model.field, o, d, background, radius=cfg.bound_radius)
            out["hit_normal"].append(h["normal"])
            out["hit_depth"].append(h["depth"])
            out["hit_mask"].append(h["hit"].float())
    return {k: torch.cat(v).reshape(view.height, view.width, -1).squeeze(-1).numpy() for k, v in out.items()}
