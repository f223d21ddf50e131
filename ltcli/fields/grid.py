"""Fast CPU field: multi-resolution dense grids with analytic trilinear gradients.

Geometry: ``sdf(x) = |x| - r0 + P(u(x)) + sum_l G_l(u(x))`` — a sphere (the grid analogue of
the MLP's geometric init), an optional fixed prior grid ``P`` (the visual hull's signed distance
minus the sphere's, set by :meth:`GridField.set_prior`; zero until then) and trainable scalar
grids at increasing resolutions (e.g. 32^3, 64^3, 128^3),
unlocked coarse-to-fine during training (a level starts at zero, so unlocking it does not change
the field). ``u(x)`` maps the axis-aligned box ``aabb`` (normalized frame, from the scene bounds)
to the unit cube. The gradient is the exact gradient of the interpolant (see ``trilinear``).

Color: a feature grid (R_c^3, C) and a tiny MLP decoder on [features, PE(view dir), normal].
"""

from __future__ import annotations

import torch
from torch import nn

from ltcli.fields.base import SurfaceField
from ltcli.fields.encoding import encoded_dim, frequency_encoding
from ltcli.fields.trilinear import trilerp


class GridField(SurfaceField):
    """Dense multi-resolution SDF grid + color feature grid. ``aabb`` (2, 3): min, max corners."""

    feature_dim = 0

    def __init__(self, aabb: torch.Tensor, sdf_resolutions: tuple[int, ...] = (32, 64, 128),
                 color_resolution: int = 96, color_channels: int = 8, decoder_width: int = 64,
                 decoder_layers: int = 2, n_freqs_view: int = 4, init_radius: float = 0.5,
                 coarse_to_fine: float = 0.3, prior_resolution: int = 0) -> None:
        super().__init__()
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        self.sdf_resolutions = tuple(int(r) for r in sdf_resolutions)
        self.color_resolution = int(color_resolution)
        self.init_radius = float(init_radius)
        self.coarse_to_fine = float(coarse_to_fine)
        self.n_freqs_view = n_freqs_view
        self.sdf_levels = nn.ParameterList(nn.Parameter(torch.zeros(r ** 3, 1)) for r in self.sdf_resolutions)
        self.color_grid = nn.Parameter(0.1 * torch.randn(self.color_resolution ** 3, color_channels))
        d_in = color_channels + encoded_dim(3, n_freqs_view) + 3
        layers: list[nn.Module] = []
        for _ in range(decoder_layers):
            layers += [nn.Linear(d_in, decoder_width), nn.ReLU()]
            d_in = decoder_width
        layers.append(nn.Linear(d_in, 3))
        self.decoder = nn.Sequential(*layers)
        self.register_buffer("n_active", torch.tensor(len(self.sdf_resolutions)))
        self.prior_resolution = int(prior_resolution)
        self.register_buffer("prior", torch.zeros(max(self.prior_resolution, 0) ** 3, 1))

    def prior_nodes(self) -> torch.Tensor:
        """World positions (R^3, 3) of the prior grid's nodes (R = ``prior_resolution``), in the
        flat order ``(ix * R + iy) * R + iz``, node ``i`` at ``u = i / (R - 1)`` of the box."""
        r = self.prior_resolution
        t = torch.linspace(0.0, 1.0, r, device=self.aabb.device)
        u = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
        return self.aabb[0] + u * (self.aabb[1] - self.aabb[0])

    @torch.no_grad()
    def set_prior(self, sdf_nodes: torch.Tensor) -> None:
        """Make the field (before its trainable levels) equal ``sdf_nodes`` (R^3,) — signed
        distances in world units at :meth:`prior_nodes` — interpolated trilinearly inside the box
        (the sphere term continues it outside)."""
        x = self.prior_nodes()
        if sdf_nodes.shape != (x.shape[0],):
            raise ValueError(f"prior needs {x.shape[0]} node values, got {tuple(sdf_nodes.shape)}")
        self.prior.copy_((sdf_nodes.to(x) - (x.norm(dim=-1) - self.init_radius))[:, None])

    def surface_box(self) -> torch.Tensor:
        """The grid box: outside it the levels repeat their boundary values, so no surface the
        images constrain lies there."""
        return self.aabb

    def table_parameters(self) -> list[tuple[nn.Parameter, str, float]]:
        """SDF level l scaled by its voxel size (world units): Adam moves each voxel a ray touches
        by about the learning rate, so ``lr_sdf`` reads as the SDF slope change per step, the same
        at every level; the color grid at scale 1."""
        ext = float((self.aabb[1] - self.aabb[0]).mean())
        sdf = [(p, "sdf", ext / (r - 1)) for p, r in zip(self.sdf_levels, self.sdf_resolutions)]
        return sdf + [(self.color_grid, "feature", 1.0)]

    # --------------------------------------------------------------- coarse to fine
    def set_progress(self, step: int, total: int) -> None:
        """Unlock SDF level l (0-based) once ``step >= total * coarse_to_fine * l / (L - 1)``."""
        n = len(self.sdf_resolutions)
        if n == 1 or self.coarse_to_fine <= 0:
            self.n_active.fill_(n)
            return
        frac = step / max(total, 1) / self.coarse_to_fine
        self.n_active.fill_(min(n, 1 + int(frac * (n - 1))))

    def _unit(self, x: torch.Tensor) -> torch.Tensor:
        lo, hi = self.aabb[0], self.aabb[1]
        return (x - lo) / (hi - lo)

    def _sdf(self, x: torch.Tensor, with_grad: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        r = x.norm(dim=-1).clamp_min(1e-9)
        sdf = r - self.init_radius
        grad = x / r[:, None] if with_grad else None
        u = self._unit(x)
        scale = 1.0 / (self.aabb[1] - self.aabb[0])
        if self.prior_resolution > 0:
            val, g = trilerp(self.prior, self.prior_resolution, u, with_grad=with_grad)
            sdf = sdf + val[:, 0]
            if with_grad:
                grad = grad + g[:, 0, :] * scale
        for level in range(int(self.n_active)):
            val, g = trilerp(self.sdf_levels[level], self.sdf_resolutions[level], u, with_grad=with_grad)
            sdf = sdf + val[:, 0]
            if with_grad:
                grad = grad + g[:, 0, :] * scale
        return sdf, grad

    # --------------------------------------------------------------- interface
    def sdf_and_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sdf, _ = self._sdf(x, with_grad=False)
        return sdf, x.new_zeros(x.shape[0], 0)

    def sdf_gradient(self, x: torch.Tensor, *, create_graph: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with torch.set_grad_enabled(create_graph and torch.is_grad_enabled()):
            sdf, grad = self._sdf(x, with_grad=True)
        return sdf, grad, x.new_zeros(x.shape[0], 0)

    def radiance(self, x: torch.Tensor, normals: torch.Tensor, view_dirs: torch.Tensor,
                 features: torch.Tensor) -> torch.Tensor:
        feat, _ = trilerp(self.color_grid, self.color_resolution, self._unit(x), with_grad=False)
        n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        h = torch.cat([feat, frequency_encoding(view_dirs, self.n_freqs_view), n], dim=-1)
        return torch.sigmoid(self.decoder(h))

    # --------------------------------------------------------------- regularization
    def smoothness(self, generator: torch.Generator | None = None, n_cells: int = 1 << 15) -> torch.Tensor:
        """Mean squared forward difference of the active SDF levels, in distance units per voxel,
        estimated on ``n_cells`` random nodes per level (the whole level when it has fewer).

        A total-variation-like prior on the grids: keeps cells no ray constrains from going
        noisy. Each level's differences are scaled by its resolution (so the penalty reads as a
        gradient magnitude squared, comparable across levels)."""
        total = self.sdf_levels[0].new_zeros(())
        for level in range(int(self.n_active)):
            res = self.sdf_resolutions[level]
            table = self.sdf_levels[level][:, 0]
            if (res - 1) ** 3 <= n_cells:
                i = torch.arange(res ** 3, device=table.device).view(res, res, res)[:-1, :-1, :-1].reshape(-1)
            else:
                ijk = torch.randint(res - 1, (n_cells, 3), generator=generator, device=table.device)
                i = (ijk[:, 0] * res + ijk[:, 1]) * res + ijk[:, 2]
            v = table[i]
            d = [table[i + step] - v for step in (res * res, res, 1)]
            total = total + sum((di * (res - 1)).square().mean() for di in d)
        return total
