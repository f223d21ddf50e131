"""Frequency (positional) encoding, NeRF style."""

from __future__ import annotations

import torch


def frequency_encoding(x: torch.Tensor, n_freqs: int, include_input: bool = True) -> torch.Tensor:
    """Encode ``x`` (N, D) as ``[x, sin(2^k x), cos(2^k x)]`` for k = 0..n_freqs-1.

    Returns (N, D * (include_input + 2 * n_freqs)). Frequencies are powers of two (no pi factor),
    as in NeRF / NeuS / IDR, so a point in the unit sphere sees periods down to 2*pi / 2^(n-1).
    """
    parts = [x] if include_input else []
    for k in range(n_freqs):
        f = 2.0 ** k
        parts.append(torch.sin(f * x))
        parts.append(torch.cos(f * x))
    return torch.cat(parts, dim=-1)


def encoded_dim(d: int, n_freqs: int, include_input: bool = True) -> int:
    """Output width of :func:`frequency_encoding` for a D-dimensional input."""
    return d * (int(include_input) + 2 * n_freqs)
