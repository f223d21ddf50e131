"""Fast CPU field: multi-resolution dense grids with analytic trilinear gradients.

Geometry: ``sdf(x) = |x| - r0 + P(u(x)) + sum_l G_l(u(x))`` — a sphere (the grid analogue of
the MLP's geometric init), an optional fixed prior grid ``P`` (the visual hull's signed distance
minus the sphere's, set by :meth:`GridField.set_prior`; zero until then) and trainable scalar
grids at increasing resolutions (e.g. 32^3, 64^3, 128^3),
unlocked coarse-to-fine during training (a level starts at zero, so unlocking it does not change
the field). ``u(x)`` maps the axis-aligned box ``aabb`` (normalized frame, from the scene bounds)
to the unit cube. The gradient is the exact gradient of the interpolant (see ``trilinear``).
A level of resolution R has R nodes on every axis, or with ``cubic_cells`` about as many cells
shaped to the box (:meth:`GridField.level_shape`), so its voxels are cubes: a box 1.7x longer
on one axis than another then gets 1.7x the nodes along it.

Color: feature grids (R_c^3, C) at one or more resolutions, concatenated, and a tiny MLP
decoder on [features, PE(view dir), normal].

Tables of ``sparse_from`` nodes per axis and more (0: none) get sparse COO gradients over the
rows a step touches (the trainer updates them with :class:`~ltcli.neus.optim.RowAdam`), so a
fine level costs per step what its samples touch, not its size (coarse tables are cheaper dense).
"""

from __future__ import annotations

import math

import torch
from torch import nn
import torch.nn.functional as F

from ltcli.fields.base import SurfaceField
from ltcli.fields.encoding import encoded_dim, frequency_encoding
from ltcli.fields.trilinear import trilerp


class GridField(SurfaceField):
    """Dense multi-resolution SDF grid + color feature grid. ``aabb`` (2, 3): min, max corners."""

    feature_dim = 0

    def __init__(self, aabb: torch.Tensor, sdf_resolutions: tuple[int, ...] = (32, 64, 128),
                 color_resolutions: tuple[int, ...] = (96,), color_channels: int = 8, decoder_width: int = 64,
                 decoder_layers: int = 2, n_freqs_view: int = 4, init_radius: float = 0.5,
                 coarse_to_fine: float = 0.3, prior_resolution: int = 0, sparse_from: int = 0,
                 cubic_cells: bool = False) -> None:
        super().__init__()
        self.register_buffer("aabb", torch.as_tensor(aabb, dtype=torch.float32).reshape(2, 3).clone())
        self.cubic_cells = bool(cubic_cells)
        self.sdf_resolutions = tuple(int(r) for r in sdf_resolutions)
        self.color_resolutions = tuple(int(r) for r in color_resolutions)
        self.sdf_shapes = tuple(self.level_shape(r) for r in self.sdf_resolutions)
        self.color_shapes = tuple(self.level_shape(r) for r in self.color_resolutions)
        self.sparse_from = int(sparse_from)
        self.init_radius = float(init_radius)
        self.coarse_to_fine = float(coarse_to_fine)
        self.n_freqs_view = n_freqs_view
        self.sdf_levels = nn.ParameterList(nn.Parameter(torch.zeros(math.prod(s), 1)) for s in self.sdf_shapes)
        self.color_levels = nn.ParameterList(nn.Parameter(0.1 * torch.randn(math.prod(s), color_channels))
                                             for s in self.color_shapes)
        d_in = color_channels * len(self.color_resolutions) + encoded_dim(3, n_freqs_view) + 3
        layers: list[nn.Module] = []
        for _ in range(decoder_layers):
            layers += [nn.Linear(d_in, decoder_width), nn.ReLU()]
            d_in = decoder_width
        layers.append(nn.Linear(d_in, 3))
        self.decoder = nn.Sequential(*layers)
        self.register_buffer("n_active", torch.tensor(len(self.sdf_resolutions)))
        self.register_buffer("max_levels", torch.tensor(len(self.sdf_resolutions)))
        self.prior_resolution = int(prior_resolution)
        self.register_buffer("prior", torch.zeros(max(self.prior_resolution, 0) ** 3, 1))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):                  # noqa: D102
        # surfaces fitted before color levels and the growth cap: one color grid, no cap
        if prefix + "color_grid" in state_dict:
            state_dict[prefix + "color_levels.0"] = state_dict.pop(prefix + "color_grid")
        state_dict.setdefault(prefix + "max_levels", torch.tensor(len(self.sdf_resolutions)))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _voxel(self, res: int) -> float:
        """Voxel edge (world units) of a level of resolution ``res``: the geometric mean extent
        over ``res - 1`` with ``cubic_cells``, else the mean extent over ``res - 1`` (the mean of
        its three edges)."""
        ext = self.aabb[1] - self.aabb[0]
        mean = float(ext.double().prod()) ** (1.0 / 3.0) if self.cubic_cells else float(ext.mean())
        return mean / (res - 1)

    def level_shape(self, res: int) -> tuple[int, int, int]:
        """Nodes per axis (x, y, z) of a level of resolution ``res``: ``res`` on every axis, or with
        ``cubic_cells`` ``round(extent / voxel) + 1`` (:meth:`_voxel`; at least 2), about
        ``(res - 1)^3`` cubic cells."""
        if not self.cubic_cells:
            return (res, res, res)
        h = self._voxel(res)
        return tuple(max(2, round(float(e) / h) + 1) for e in (self.aabb[1] - self.aabb[0]).double())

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

    def _sparse(self, res: int) -> bool:
        return 0 < self.sparse_from <= res

    def table_parameters(self) -> list[tuple[nn.Parameter, str, float, bool]]:
        """SDF level l scaled by its voxel size (world units): Adam moves each voxel a ray touches
        by about the learning rate, so ``lr_sdf`` reads as the SDF slope change per step, the same
        at every level; the color grids at scale 1."""
        sdf = [(p, "sdf", self._voxel(r), self._sparse(r)) for p, r in zip(self.sdf_levels, self.sdf_resolutions)]
        return sdf + [(p, "feature", 1.0, self._sparse(r)) for p, r in zip(self.color_levels, self.color_resolutions)]

    # --------------------------------------------------------------- coarse to fine
    def scheduled_levels(self, step: int, total: int) -> int:
        """SDF levels due at ``step``: level l (0-based) once ``step >= total * coarse_to_fine * l / (L - 1)``."""
        n = len(self.sdf_resolutions)
        if n == 1 or self.coarse_to_fine <= 0:
            return n
        frac = step / max(total, 1) / self.coarse_to_fine
        return min(n, 1 + int(frac * (n - 1)))

    def set_progress(self, step: int, total: int) -> None:
        """Activate the scheduled SDF levels, up to the cap :meth:`stop_growth` set (none until then)."""
        self.n_active.fill_(min(self.scheduled_levels(step, total), int(self.max_levels)))

    def stop_growth(self) -> None:
        """Keep the resolution where it is: no further SDF level is activated (saved with the model)."""
        self.max_levels.fill_(int(self.n_active))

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
            val, g = trilerp(self.sdf_levels[level], self.sdf_shapes[level], u, with_grad=with_grad,
                             sparse=self._sparse(self.sdf_resolutions[level]))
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

    def shading_inputs(self, x: torch.Tensor, normals: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """[color grid features (N, C * levels), unit normal (N, 3)]."""
        u = self._unit(x)
        feat = torch.cat([trilerp(t, shape, u, with_grad=False, sparse=self._sparse(r))[0]
                          for t, shape, r in zip(self.color_levels, self.color_shapes, self.color_resolutions)], dim=-1)
        n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        return torch.cat([feat, n], dim=-1)

    def decode_radiance(self, inputs: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """The decoder on [features, PE(view dir), normal]."""
        h = torch.cat([inputs[:, :-3], frequency_encoding(view_dirs, self.n_freqs_view), inputs[:, -3:]], dim=-1)
        return torch.sigmoid(self.decoder(h))

    # --------------------------------------------------------------- regularization
    def _rows(self, table: torch.Tensor, res: int, i: torch.Tensor) -> torch.Tensor:
        """``table[i, 0]`` of a level (rows, 1), with a sparse gradient when it has one."""
        if not self._sparse(res):
            return table[:, 0][i]
        return F.embedding(i, table, sparse=True)[:, 0]

    def smoothness(self, generator: torch.Generator | None = None, n_cells: int = 1 << 15, order: int = 1
                   ) -> torch.Tensor:
        """A prior on the active SDF levels, estimated on ``n_cells`` random nodes per level (the
        whole level when it has fewer), with each level's differences scaled by its ``R - 1``
        (comparable across levels).

        ``order`` 1: the mean squared forward difference along each axis, in distance units per
        unit of the box (a gradient magnitude squared). A total-variation-like prior: keeps cells
        no ray constrains from going noisy, but also pays for any large-scale departure of the
        levels from zero, so it pulls weakly constrained surface toward what they are a residual
        over (the visual hull).

        ``order`` 2: the mean squared central second difference ``v[i-1] - 2 v[i] + v[i+1]``
        along each axis: the slope change from one node to the next, zero for a linear level. It
        damps node-scale noise as ``order`` 1 does (4x as strongly for alternating values) while a
        smooth departure of curvature ``k`` (per unit of the box squared) pays only
        ``(k / (R - 1))^2``."""
        if order not in (1, 2):
            raise ValueError(f"smoothness order must be 1 or 2, got {order}")
        lo = order - 1                                     # leading nodes per axis without the backward neighbour
        total = self.sdf_levels[0].new_zeros(())
        for level in range(int(self.n_active)):
            res, shape = self.sdf_resolutions[level], self.sdf_shapes[level]
            table = self.sdf_levels[level]
            span = [r - 1 - lo for r in shape]             # nodes per axis with the neighbours the order needs
            if math.prod(span) <= n_cells:
                i = torch.arange(table.shape[0], device=table.device).view(shape)[lo:-1, lo:-1, lo:-1].reshape(-1)
            else:
                # one draw over the longest axis' span, scaled to each axis' (a cube: the draw itself)
                cells = torch.tensor(span, device=table.device)
                top = int(cells.max())
                ijk = lo + torch.randint(top, (n_cells, 3), generator=generator, device=table.device) * cells // top
                i = (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]
            v = self._rows(table, res, i)
            steps = (shape[1] * shape[2], shape[2], 1)
            terms = []
            for step, r in zip(steps, shape):
                d = self._rows(table, res, i + step) - v
                if order == 2:
                    d = d - (v - self._rows(table, res, i - step))
                terms.append((d * (r - 1)).square().mean())
            total = total + sum(terms)
        return total
