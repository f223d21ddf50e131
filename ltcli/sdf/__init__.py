"""Signed distance fields: the interface (``SDF``), analytic shapes, dense grids, mesh baking."""

from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF

__all__ = ["SDF", "GridSDF"]
