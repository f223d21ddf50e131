"""The SDF interface every surface implements (analytic, grid, mesh-baked, fitted NeuS).

Frame: the normalized world frame (object inside the unit sphere, +Z up, see ``ltcli.lights``).
Units: world units of that frame. Sign: positive outside, negative inside.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:  # pragma: no cover
    from ltcli.sdf.grid import GridSDF


class SDF:
    """A signed distance field f: R^3 -> R.

    Subclasses implement ``__call__``; ``gradient`` defaults to autograd through it.
    ``lipschitz`` is an upper bound of |grad f| (1.0 for true distances); tracers divide
    their steps by it when asked to.
    """

    lipschitz: float = 1.0

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Points (N, 3) float32/float64 -> signed distances (N,), same dtype and device."""
        raise NotImplementedError

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """Points (N, 3) -> grad f (N, 3), not normalized (autograd through ``__call__``)."""
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self(xg).sum(), xg)
        return g

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        """Unit outward normals (N, 3): the normalized gradient (zero where the gradient is)."""
        return torch.nn.functional.normalize(self.gradient(x), dim=-1)

    def to_grid(self, res: int = 128, bound: float = 1.0) -> "GridSDF":
        """Sample on a res^3 corner-aligned grid over [-bound, bound]^3 (the fast-kernel path)."""
        from ltcli.sdf.grid import GridSDF

        return GridSDF.from_function(self, res=res, bound=bound)
