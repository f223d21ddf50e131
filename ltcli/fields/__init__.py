"""Surface field representations (SDF + radiance) behind one interface, :class:`SurfaceField`.

``mlp``  — the paper's SDF MLP (8 x 256, skip into layer 4, 8 PE frequencies, geometric init,
Softplus beta=100) and radiance MLP (4 x 256, view-direction encoding). For GPUs.
``grid`` — a multi-resolution dense grid (scalar SDF levels summed coarse-to-fine on top of a
sphere prior, plus a feature grid with a tiny color decoder) with analytic trilinear gradients,
so the eikonal loss needs no double backward. The CPU default.
"""

from ltcli.fields.base import SurfaceField
from ltcli.fields.config import FieldConfig, build_field

__all__ = ["FieldConfig", "SurfaceField", "build_field"]
