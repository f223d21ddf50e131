"""Adam for dense-grid tables with sparse (row) gradients: only the touched rows move; and the
guard that keeps Adam's moments out of the subnormal float range.

A step of a NeuS batch touches a small share of a fine grid's rows (its samples' cell corners),
so dense Adam spends most of its time on rows with zero gradient (and its moments still move
them). :class:`RowAdam` is the lazy Adam of TensorFlow's ``LazyAdam`` and torch's
``SparseAdam``: the rows in a parameter's sparse COO gradient get the Adam update (moments and
parameter); the other rows, and their moments, stay as they are.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit

from ltcli.fields.trilinear import row_slot
from ltcli.fields.trilinear_numba import compact_row

#: Adam moments of smaller magnitude are set to zero by :func:`zero_vanishing_moments`
VANISHING_MOMENT = 1e-35
#: ... which the trainer calls every this many steps, so a first moment at the guard (decaying
#: by beta1 = 0.9 per step, 64 steps from 1e-35 to the subnormal range) is zeroed before it gets there
MOMENT_GUARD_EVERY = 32


@torch.no_grad()
def zero_vanishing_moments(optimizer: torch.optim.Optimizer, below: float = VANISHING_MOMENT) -> None:
    """Set the Adam moments (``exp_avg``, ``exp_avg_sq``) of ``optimizer`` whose magnitude is
    below ``below`` to exactly zero, in place.

    The moments of grid rows no ray touches any more decay geometrically (0.9 and 0.99 per step)
    through the subnormal range (|x| < 1.2e-38 in float32), where x86 cores take a slow microcode
    path per operation: after 6600 lego steps 60-73 % of the color grids' moments were subnormal
    and the fused Adam update made a training step 1.6x slower (README design notes). Values
    this small move nothing: a first moment below 1e-35 against the tables' epsilon of 1e-15
    moves its parameter by under 1e-20 of the learning rate, and a second moment below 1e-35
    changes the step's denominator by under 3.2e-18. (Flushing subnormals process-wide instead,
    ``torch.set_flush_denormal``, crashed SciPy's cKDTree on repeated points.)"""
    for state in optimizer.state.values():
        for key in ("exp_avg", "exp_avg_sq"):
            if key in state:
                state[key].masked_fill_(state[key].abs() < below, 0.0)


@njit(cache=True)
def _adam_rows(p, m, v, rows, vals, slot, lr, beta1, beta2, eps, bias1, bias2):
    """Adam update of the rows ``rows`` (K,) of ``p``, ``m``, ``v`` (M, C) with gradient rows
    ``vals`` (K, C); repeated rows are summed first (``slot`` (M,) int32 scratch, all -1)."""
    n_in, c_dim = vals.shape
    uniq = np.empty(n_in, np.int64)
    g = np.zeros((n_in, c_dim), vals.dtype)
    n = 0
    for i in range(n_in):
        s, n = compact_row(slot, uniq, n, rows[i])
        for c in range(c_dim):
            g[s, c] += vals[i, c]
    step = lr / bias1
    sq2 = math.sqrt(bias2)
    for s in range(n):
        r = uniq[s]
        slot[r] = -1
        for c in range(c_dim):
            gi = g[s, c]
            m[r, c] = beta1 * m[r, c] + (1.0 - beta1) * gi
            v[r, c] = beta2 * v[r, c] + (1.0 - beta2) * gi * gi
            p[r, c] -= step * m[r, c] / (math.sqrt(v[r, c]) / sq2 + eps)


class RowAdam(torch.optim.Optimizer):
    """Adam over 2-D parameters (M, C) whose gradients are sparse COO tensors over rows.

    Bias correction counts the parameter's steps (as torch's Adam). CPU parameters are updated
    in one Numba pass, others by coalescing the gradient and indexing."""

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps})

    @torch.no_grad()
    def step(self, closure=None):                                             # noqa: D102
        for group in self.param_groups:
            lr, (b1, b2), eps = group["lr"], group["betas"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                if not p.grad.is_sparse or p.dim() != 2:
                    raise ValueError("RowAdam needs 2-D parameters with sparse COO gradients")
                st = self.state[p]
                if not st:
                    st["step"] = torch.tensor(0.0)
                    st["exp_avg"] = torch.zeros_like(p)
                    st["exp_avg_sq"] = torch.zeros_like(p)
                st["step"] += 1.0
                t = float(st["step"])
                bias1, bias2 = 1.0 - b1 ** t, 1.0 - b2 ** t
                m, v, g = st["exp_avg"], st["exp_avg_sq"], p.grad
                if p.device.type == "cpu":
                    _adam_rows(p.detach().numpy(), m.numpy(), v.numpy(), g._indices()[0].contiguous().numpy(),
                               g._values().contiguous().numpy(), row_slot(p.shape[0]), lr, b1, b2, eps, bias1, bias2)
                    continue
                g = g.coalesce()
                rows, vals = g.indices()[0], g.values()
                m_r = m[rows].mul_(b1).add_(vals, alpha=1.0 - b1)
                v_r = v[rows].mul_(b2).addcmul_(vals, vals, value=1.0 - b2)
                m[rows], v[rows] = m_r, v_r
                p[rows] -= (lr / bias1) * m_r / (v_r.sqrt() / math.sqrt(bias2) + eps)
        return None
