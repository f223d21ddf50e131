"""The small ReLU MLP shared by the BRDF prior and the factorization networks."""

from __future__ import annotations

import torch
from torch import nn


class SkipMLP(nn.Module):
    """``depth`` hidden layers of ``width`` ReLU units, the input concatenated again into the
    hidden layer with 0-based index ``skip_at`` (NeRFactor's ``mlp_skip_at``; 2 = "into the 3rd
    layer"), then a linear head to ``d_out``. (N, d_in) -> (N, d_out), activation left to caller."""

    def __init__(self, d_in: int, d_out: int, width: int = 128, depth: int = 4, skip_at: int | None = 2) -> None:
        super().__init__()
        self.skip_at = skip_at
        layers = []
        for i in range(depth):
            fan_in = d_in if i == 0 else width
            if skip_at is not None and i == skip_at and i > 0:
                fan_in += d_in
            layers.append(nn.Linear(fan_in, width))
        self.hidden = nn.ModuleList(layers)
        self.head = nn.Linear(width, d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x
        for i, lin in enumerate(self.hidden):
            if self.skip_at is not None and i == self.skip_at and i > 0:
                h = torch.cat([h, x], dim=-1)
            h = torch.relu(lin(h))
        return self.head(h)
