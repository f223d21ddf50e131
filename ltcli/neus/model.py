"""A NeuS model: a surface field and the learned logistic sharpness ``s`` (inverse std)."""

from __future__ import annotations

import torch
from torch import nn

from ltcli.fields.base import SurfaceField
from ltcli.neus.occupancy import OccupancyGrid


class NeuSModel(nn.Module):
    """``field`` plus ``variance`` with ``s = exp(10 * variance)`` (NeuS' SingleVarianceNetwork),
    raised to the buffer ``s_floor`` where it is below (the trainer's ``sharpness_final``
    schedule; 0: off; part of the state, so checkpoints and snapshots carry it), and optionally
    the ``occupancy`` grid the marching sampler skips empty space with (its state is part of the
    model's, so checkpoints carry it)."""

    def __init__(self, field: SurfaceField, init_variance: float = 0.3, occupancy: OccupancyGrid | None = None) -> None:
        super().__init__()
        self.field = field
        self.variance = nn.Parameter(torch.tensor(float(init_variance)))
        self.occupancy = occupancy
        self.register_buffer("s_floor", torch.zeros(()))   # lower bound on s (schedule.sharpness_floor)

    def inv_s(self) -> torch.Tensor:
        """Scalar sharpness s (1/length units): ``exp(10 * variance)`` clipped to [1e-6, 1e6], raised
        to ``s_floor`` where it is below. The raise carries no gradient, so the learned value keeps
        following the loss beneath the floor (and takes over where it climbs past it)."""
        s = torch.exp(self.variance * 10.0).clamp(1e-6, 1e6)
        return s + (self.s_floor - s).clamp_min(0.0).detach()
