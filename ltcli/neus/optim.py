"""Adam for dense-grid tables with sparse (row) gradients: only the touched rows move.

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
