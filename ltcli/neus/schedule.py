"""Learning-rate and annealing schedules, scaled to the iteration count.

The paper (supplementary §3.2): linear warm-up from 0 over the first 5k of 150k iterations,
then cosine decay to 1/10 of the peak (5e-4 -> 5e-5). ``warmup_frac = 5000 / 150000``.
An exponential decay (log-linear, as dense-grid systems like DVGO decay) is the alternative.
"""

from __future__ import annotations

import math

PAPER_WARMUP_FRAC = 5000.0 / 150000.0
PAPER_FINAL_RATIO = 5e-5 / 5e-4
LR_DECAYS = ("cosine", "exp")


def lr_factor(step: int, total: int, warmup_frac: float = PAPER_WARMUP_FRAC,
              final_ratio: float = PAPER_FINAL_RATIO, decay: str = "cosine") -> float:
    """Multiplier of the peak learning rate at ``step`` (0-based) of ``total``.

    ``step / warmup`` during warm-up (``warmup = round(total * warmup_frac)``), then, with p the
    progress through the rest, ``final + (1 - final) * (1 + cos(pi * p)) / 2`` (``decay``
    "cosine") or ``final ** p`` ("exp": the same fraction of the rate lost per step)."""
    if decay not in LR_DECAYS:
        raise ValueError(f"unknown decay '{decay}' (choose from {', '.join(LR_DECAYS)})")
    warmup = int(round(total * warmup_frac))
    if step < warmup:
        return step / warmup
    p = min(1.0, (step - warmup) / max(total - warmup, 1))
    if decay == "exp":
        return final_ratio ** p
    return final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + math.cos(math.pi * p))


def smoothness_factor(step: int, total: int, final_ratio: float) -> float:
    """Multiplier of the grid smoothness weight at ``step`` of ``total``: ``final_ratio ** p``
    with ``p = step / total`` (1 at the start, ``final_ratio`` at the end; 1 throughout for
    ``final_ratio`` 1), so the prior that settles the early surface gives way to the images late."""
    return final_ratio ** min(1.0, step / max(total, 1))


def sharpness_floor(step: int, total: int, start: float, final: float) -> float:
    """Lower bound on the NeuS sharpness s at ``step`` of ``total``: ``start * (final / start) ** p``
    with ``p = step / total`` (log-linear from ``start`` to ``final``); 0 when ``final`` is 0 (off)."""
    if final <= 0:
        return 0.0
    return start * (final / start) ** min(1.0, step / max(total, 1))


def cos_anneal_ratio(step: int, total: int, anneal_frac: float) -> float:
    """NeuS' cosine-annealing ratio: 0 -> 1 linearly over ``anneal_frac * total`` steps."""
    end = anneal_frac * total
    return 1.0 if end <= 0 else min(1.0, step / end)
