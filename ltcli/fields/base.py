"""The interface every surface field implements.

Frames and units: points are in the normalized world frame (object inside the unit sphere),
float32; directions are unit vectors in the same frame; colors are linear RGB in [0, 1].
"""

from __future__ import annotations

import torch
from torch import nn


class SurfaceField(nn.Module):
    """A signed distance field with a geometry feature, and a view-dependent radiance field.

    Subclasses implement :meth:`sdf_and_features`, :meth:`sdf_gradient`, :meth:`shading_inputs` and
    :meth:`decode_radiance` (their composition is :meth:`radiance`).
    """

    #: width of the geometry feature passed from the SDF to the radiance field
    feature_dim: int = 0

    def sdf_and_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (N, 3) -> (sdf (N,), features (N, feature_dim))."""
        raise NotImplementedError

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, 3) -> signed distance (N,), > 0 outside."""
        return self.sdf_and_features(x)[0]

    def sdf_gradient(self, x: torch.Tensor, *, create_graph: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x (N, 3) -> (sdf (N,), gradient (N, 3) not normalized, features (N, feature_dim)).

        With ``create_graph`` the gradient stays differentiable w.r.t. the parameters (for the
        eikonal loss and for normals fed to the radiance field during training).
        """
        raise NotImplementedError

    def shading_inputs(self, x: torch.Tensor, normals: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """Points (N, 3), SDF gradients (N, 3), geometry features (N, F) -> the radiance decoder's
        per-point inputs (N, K): everything it sees but the view direction. Deferred shading
        averages them along a ray (compositing weights) and decodes once per ray."""
        raise NotImplementedError

    def decode_radiance(self, inputs: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """Shading inputs (N, K) (:meth:`shading_inputs`, or their weighted mean along a ray),
        unit ray directions (N, 3) (camera -> point) -> linear RGB (N, 3) in [0, 1]."""
        raise NotImplementedError

    def radiance(self, x: torch.Tensor, normals: torch.Tensor, view_dirs: torch.Tensor,
                 features: torch.Tensor) -> torch.Tensor:
        """Points (N, 3), SDF gradients (N, 3), unit ray directions (N, 3) (camera -> point),
        geometry features (N, F) -> linear RGB (N, 3) in [0, 1]."""
        return self.decode_radiance(self.shading_inputs(x, normals, features), view_dirs)

    def surface_box(self) -> torch.Tensor | None:
        """(2, 3) min / max corners of a box that holds the whole surface (normalized frame), or
        None when only the bounding sphere bounds it (the default)."""
        return None

    def table_parameters(self) -> list[tuple[torch.nn.Parameter, str, float, bool]]:
        """Dense-grid tables as (parameter, kind, scale, sparse): kind "sdf" (distance values,
        learning rate ``lr_sdf * scale``) or "feature" (``lr_grid * scale``); ``sparse``: its
        gradient is a sparse COO tensor over rows (updated by a lazy Adam). None by default."""
        return []

    def scheduled_levels(self, step: int, total: int) -> int:
        """Resolution levels the coarse-to-fine schedule activates at ``step`` of ``total`` (1: the
        field has no levels; the default)."""
        return 1

    def stop_growth(self) -> None:
        """Activate no further resolution level (default: nothing to stop)."""

    def set_progress(self, step: int, total: int) -> None:
        """Coarse-to-fine hook, called by the trainer before each step (default: nothing)."""
