"""Exposure rules: one scalar per probe that multiplies its light before shading.

A factorization recovers albedo and light only up to a common scale (albedo x k, light / k
render the same images), so a probe in its own units relights a model whose learned light came
out k times too dark (albedo k times too bright) renders k times too bright. The rules (``RULES``):

- ``none`` (ltrace's default): s = 1. The probe is used in its own units; the relit image is
  exactly what the model predicts. Evaluation reports raw numbers *and* numbers after a
  per-channel least-squares alignment to the ground truth (``ltcli.metrics.image``), which any
  global exposure cancels, so no rule is needed to make the aligned numbers fair, and the raw
  numbers show the scale error honestly instead of hiding it behind a rule.
- ``match-mean``: per probe, s = E[Y(L_learned)] / E[Y(L_probe)], E the solid-angle-weighted
  mean over the sphere and Y the luma below: the probe is given the learned light's power.
- ``match-learned``: one s for the whole set of probes, s = E[Y(L_learned)] / mean over probes
  of E[Y(L_probe)] (solid-angle weighted, linear): the paper's idea without its squaring, so the
  probes keep their relative brightness.
- ``paper``: the L-Tracing code's rule exactly (``models/frameworks/surf.py``, ``_render_pts``
  of github.com/ziyc/L-Tracing): one s for the whole set,
  s = (sum_texels Y(L_learned) * n_probes / sum_probes sum_texels Y(L_probe)) ** 2, plain texel
  sums (no solid-angle weights: polar texels, 1/10 of the equator's solid angle on 16 x 32,
  count fully), Y = 0.2989 R + 0.5870 G + 0.1140 B (their ``rgb2gray``). Why ltrace does not
  default to it: the square has no physical reading (scaling a light by k scales a render by k,
  so a light-ratio correction should enter once), the scale of one probe depends on which other
  probes are in the set, and unweighted sums over-count the poles; it is kept to reproduce the
  paper's numbers.

Lights are (L, 3) linear RGB radiance on an h x w ``LightGrid`` (row-major texels).
"""

from __future__ import annotations

import numpy as np

from ltcli.errors import LtraceError
from ltcli.lights import LightGrid

RULES = ("none", "match-mean", "match-learned", "paper")
#: luma weights of the L-Tracing code's ``rgb2gray`` (used by every rule that needs a brightness)
LUMA = np.array([0.2989, 0.5870, 0.1140])


def luma(light: np.ndarray) -> np.ndarray:
    """(..., 3) linear RGB -> (...,) float64 luma Y = 0.2989 R + 0.5870 G + 0.1140 B."""
    return np.asarray(light, np.float64) @ LUMA


def mean_luma(light: np.ndarray, grid: LightGrid) -> float:
    """Solid-angle-weighted mean luma of an (L, 3) light over the sphere: sum(Y dOmega) / 4 pi."""
    light = np.asarray(light)
    if light.shape != (grid.n, 3):
        raise LtraceError(f"light of shape {light.shape} does not match the {grid.h}x{grid.w} grid")
    return float(luma(light) @ grid.solid_angles / grid.solid_angles.sum())


def exposure_scales(rule: str, probe_lights: list[np.ndarray], grid: LightGrid,
                    learned: np.ndarray | None = None) -> list[float]:
    """One multiplier per probe light (each (L, 3) on ``grid``) under ``rule`` (see module docstring).

    Every rule but ``none`` needs the learned light (L, 3); a zero learned or probe light is an error.
    """
    if rule not in RULES:
        raise LtraceError(f"--exposure must be one of {', '.join(RULES)}; got {rule!r}")
    if not probe_lights:
        raise LtraceError("exposure: no probe given")
    if rule == "none":
        return [1.0] * len(probe_lights)
    if learned is None:
        raise LtraceError(f"--exposure {rule} needs the learned light of a factors artifact")
    if rule == "paper":
        total = float(sum(luma(p).sum() for p in probe_lights))
        if total <= 0:
            raise LtraceError("--exposure paper: the probes have no positive luma")
        s = (float(luma(learned).sum()) * len(probe_lights) / total) ** 2
        return [s] * len(probe_lights)
    m_learned = mean_luma(learned, grid)
    m_probes = [mean_luma(p, grid) for p in probe_lights]
    if m_learned <= 0 or min(m_probes) <= 0:
        raise LtraceError(f"--exposure {rule}: the learned light or a probe has no positive luma")
    if rule == "match-mean":
        return [m_learned / m for m in m_probes]
    s = m_learned / float(np.mean(m_probes))
    return [s] * len(probe_lights)
