"""Visibility recomputed per training batch (``--visibility-online ltrace|volume``), as the paper's
stage 2 does, instead of read from the visibility artifact's maps.

Each call traces the batch's surface points (P, 3) with unit normals (P, 3) (normalized world
frame) toward every texel direction of the light grid (``LightGrid.directions``, row-major
lat-long, +Z up) through the tracing API: ``ltrace`` = L-Tracing (``trace_visibility``: the Numba
kernel on a CPU grid SDF, torch otherwise, or the one ``backend`` names; binary), ``volume`` = NeuS volume integration
(``volume_visibility``: 64 + 128 samples per ray; continuous). Back-facing pairs are 0. The SDF and
the tracer settings are those the visibility artifact was made with (``online_sdf``), so online
L-Tracing reproduces the stored maps' decisions on the same points.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ltcli.lights import LightGrid
from ltcli.sdf.base import SDF
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.params import LTraceParams
from ltcli.tracing.volume import VolumeParams, volume_visibility

ONLINE_METHODS = ("ltrace", "volume")


@dataclass
class OnlineVisibility:
    """Callable (points (P, 3), normals (P, 3)) -> V (P, L) float32 in [0, 1] on the inputs'
    device; ``seconds`` / ``calls`` accumulate the time spent tracing."""

    method: str
    sdf: SDF
    grid: LightGrid
    lt: LTraceParams = field(default_factory=LTraceParams)
    device: str = "cpu"
    backend: str = "auto"             # L-Tracing backend (ltcli.tracing.ltrace.BACKENDS)
    seconds: float = 0.0
    calls: int = 0

    def __post_init__(self) -> None:
        if self.method not in ONLINE_METHODS:
            raise ValueError(f"online visibility must be one of {', '.join(ONLINE_METHODS)}; got {self.method!r}")
        self._dirs = self.grid.directions.astype(np.float32)

    def __call__(self, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
        t0 = time.perf_counter()
        p = points.detach().cpu().numpy().astype(np.float32)
        n = normals.detach().cpu().numpy().astype(np.float32)
        if self.method == "ltrace":
            vis = trace_visibility(self.sdf, p, n, self._dirs, self.lt, backend=self.backend).vis.astype(np.float32)
        else:
            vp = VolumeParams(start=self.lt.start, sphere_radius=self.lt.sphere_radius, seed=self.calls)
            vis = volume_visibility(self.sdf, p, n, self._dirs, vp, device=self.device)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return torch.as_tensor(vis).to(points.device)
