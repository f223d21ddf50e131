"""Light probes for relighting: find the file, put it on the light grid, rotate it, OLAT lights.

- **Resolution** (``resolve_probe``): a path that exists is used as given; a bare name such as
  ``city.exr`` is looked up in the current folder, then in each folder of ``$LTRACE_PROBES``
  (``os.pathsep``-separated), first match wins.
- **Preparation** (``prepare_probe``): read and validate with ``ltcli.io.probes`` (EXR or Radiance
  HDR, lat-long 2:1, finite), rotate about +Z by ``rotate_deg`` at the *source* resolution
  (``probes.rotate_probe``: +90 turns what faced +X to face +Y), then resample by area to the
  h x w light grid (``probes.resample_probe``, default filter "sphere": the integral
  sum(L * dOmega) is preserved exactly). Negative texel values (lossy EXR compression) are
  clamped to 0 and their count is kept in ``PreparedProbe.negatives_clamped``; a probe that is
  negative or zero everywhere leaves no light and is an error.
- **OLAT** (``olat_light``): one texel at radiance ``intensity``, every other texel 0.

Light arrays are linear RGB radiance, (h * w, 3) float32, row-major texels of
``ltcli.lights.LightGrid`` (texel k = row * w + col, world frame +Z up).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ltcli.errors import LtraceError
from ltcli.io import probes
from ltcli.lights import LightGrid

PROBES_ENV = "LTRACE_PROBES"


def resolve_probe(name: str | os.PathLike, cwd: Path | None = None) -> Path:
    """The probe file ``name`` names (see module docstring); one-line error listing where it looked."""
    p = Path(name).expanduser()
    if p.is_absolute() or p.parent != Path("."):
        if p.is_file():
            return p
        raise LtraceError(f"light probe {p} does not exist")
    here = Path.cwd() if cwd is None else Path(cwd)
    folders = [here] + [Path(f).expanduser() for f in os.environ.get(PROBES_ENV, "").split(os.pathsep) if f]
    for folder in folders:
        cand = folder / p
        if cand.is_file():
            return cand
    looked = ", ".join(str(f) for f in folders)
    raise LtraceError(f"light probe {p} not found (looked in {looked}; set ${PROBES_ENV} to add folders)")


@dataclass(frozen=True)
class PreparedProbe:
    """A probe on a light grid. ``light``: (grid.n, 3) float32 linear radiance before exposure;
    ``source_size``: (H, W) of the file; ``negatives_clamped``: texel channels of the file set to 0
    (``min_value``: the most negative one, 0.0 when none)."""

    name: str
    path: Path
    light: np.ndarray
    grid: LightGrid
    rotate_deg: float
    source_size: tuple[int, int]
    negatives_clamped: int
    min_value: float


def probe_name(path: Path) -> str:
    """The name a probe's outputs are filed under: the file name without its extension."""
    return Path(path).stem


def _on_grid(src: np.ndarray, report: probes.ProbeReport, grid: LightGrid, rotate_deg: float, filter: str,
             what: str) -> np.ndarray:
    """Validated, clamped (H, W, 3) -> rotated, resampled (grid.n, 3) float32; empty light is an error."""
    if rotate_deg:
        src = probes.rotate_probe(src, rotate_deg)
    light = probes.resample_probe(src, grid.h, grid.w, filter=filter).reshape(-1, 3)
    if not (light > 0).any():
        clamped = f" ({report.negatives_clamped} negative values clamped to 0)" if report.negatives_clamped else ""
        raise probes.ProbeError(f"{what}: no positive radiance anywhere{clamped}; it would light nothing")
    return light


def prepare_light(img: np.ndarray, grid: LightGrid, rotate_deg: float = 0.0, *, filter: str = "sphere",
                  what: str = "probe") -> tuple[np.ndarray, probes.ProbeReport]:
    """A lat-long image (H, W, 3) -> ((grid.n, 3) float32 light, clamping report); see module docstring."""
    src, report = probes.validate_probe(img, what=what)
    return _on_grid(src, report, grid, rotate_deg, filter, what), report


def prepare_probe(path: str | os.PathLike, grid: LightGrid, rotate_deg: float = 0.0, *,
                  filter: str = "sphere") -> PreparedProbe:
    """Read the probe file ``path`` and put it on ``grid`` (see module docstring)."""
    p = Path(path)
    if not np.isfinite(rotate_deg):
        raise LtraceError(f"--rotate must be a finite number of degrees, got {rotate_deg}")
    src, report = probes.read_probe_report(p)
    light = _on_grid(src, report, grid, float(rotate_deg), filter, f"light probe {p}")
    return PreparedProbe(name=probe_name(p), path=p, light=light, grid=grid, rotate_deg=float(rotate_deg),
                         source_size=(src.shape[0], src.shape[1]), negatives_clamped=report.negatives_clamped,
                         min_value=report.min_value)


def parse_texels(spec: str, grid: LightGrid) -> list[int]:
    """OLAT texels from a comma-separated list of texel indices ``k`` or ``row:col`` pairs
    (e.g. ``"37,4:10"``), each in range for ``grid``; duplicates dropped, order kept."""
    out: list[int] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        try:
            if ":" in item:
                r, c = (int(v) for v in item.split(":"))
                if not (0 <= r < grid.h and 0 <= c < grid.w):
                    raise ValueError
                k = r * grid.w + c
            else:
                k = int(item)
                if not 0 <= k < grid.n:
                    raise ValueError
        except ValueError:
            raise LtraceError(f"--olat {item!r}: expected a texel index 0..{grid.n - 1} or row:col within "
                              f"{grid.h}x{grid.w}") from None
        if k not in out:
            out.append(k)
    if not out:
        raise LtraceError(f"--olat {spec!r}: no texel given")
    return out


def olat_light(grid: LightGrid, texel: int, intensity: float = 1.0) -> np.ndarray:
    """(grid.n, 3) float32: texel ``texel`` at white radiance ``intensity``, all others 0."""
    if not 0 <= texel < grid.n:
        raise LtraceError(f"OLAT texel {texel} outside the {grid.h}x{grid.w} light grid")
    light = np.zeros((grid.n, 3), np.float32)
    light[texel] = intensity
    return light
