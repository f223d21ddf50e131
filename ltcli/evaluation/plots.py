"""Speed / accuracy plots (PNG, matplotlib's Agg backend; no display needed).

- ``pareto_plot``: one point per configuration (wall seconds, accuracy), log-time axis, the
  Pareto front (no other point is both faster and at least as accurate) drawn as a step line
  and its points labelled.
- ``curve_plot``: accuracy vs wall time curves, e.g. PSNR of one method as training goes on, or
  one per method across its knob settings.
- ``report_plots``: the plots an evaluation's records support (relit PSNR Pareto vs chain time,
  novel-view PSNR vs chain time).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ltcli.errors import LtraceError
from ltcli.evaluation.records import Record
from ltcli.io.images import atomic_path


def pareto_front(seconds: Sequence[float], values: Sequence[float], higher_is_better: bool = True) -> list[int]:
    """Indices of the Pareto-optimal points, fastest first: a point is on the front when no
    other point is at most as slow and strictly better, or strictly faster and at least as good."""
    t = np.asarray(seconds, np.float64)
    v = np.asarray(values, np.float64) * (1.0 if higher_is_better else -1.0)
    if t.shape != v.shape:
        raise LtraceError("pareto_front: need as many times as values")
    front = []
    for i in range(len(t)):
        dominated = np.any(((t <= t[i]) & (v > v[i])) | ((t < t[i]) & (v >= v[i])))
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: (t[i], -v[i]))


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pareto_plot(path: str | Path, labels: Sequence[str], seconds: Sequence[float], values: Sequence[float],
                ylabel: str, higher_is_better: bool = True, title: str = "") -> list[int]:
    """Write the Pareto plot PNG; returns the front's indices (``pareto_front``)."""
    if not labels or not (len(labels) == len(seconds) == len(values)):
        raise LtraceError("pareto plot: need one label, time and value per point (at least one)")
    if min(seconds) <= 0:
        raise LtraceError("pareto plot: wall times must be positive (log axis)")
    front = pareto_front(seconds, values, higher_is_better)
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    ax.scatter(seconds, values, color="0.6", zorder=2, label="configurations")
    ft = [seconds[i] for i in front]
    fv = [values[i] for i in front]
    ax.step(ft, fv, where="post", color="C3", zorder=3, label="Pareto front")
    ax.scatter(ft, fv, color="C3", zorder=4)
    for i in front:
        ax.annotate(labels[i], (seconds[i], values[i]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("wall time (s, log)")
    ax.set_ylabel(ylabel + (" (higher is better)" if higher_is_better else " (lower is better)"))
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return front


def curve_plot(path: str | Path, curves: dict[str, tuple[Sequence[float], Sequence[float]]], ylabel: str = "PSNR (dB)",
               title: str = "") -> None:
    """Write a PNG with one line per label: ``curves[label] = (wall seconds, values)``."""
    if not curves:
        raise LtraceError("curve plot: no curve given")
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for label, (t, v) in curves.items():
        if len(t) != len(v) or not len(t):
            raise LtraceError(f"curve plot: curve {label!r} needs equally many (>= 1) times and values")
        ax.plot(t, v, marker="o", ms=3, label=label)
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def report_plots(folder: str | Path, records: list[Record]) -> list[str]:
    """Into ``folder`` (existing): ``pareto_relight.png`` (relit PSNR, aligned, vs the wall seconds
    of the method's whole chain, ``time``/``total``; Pareto front) and ``psnr_vs_time.png``
    (novel-view PSNR vs the same), each only when the records hold such points; returns the file
    names written."""
    folder = Path(folder)
    made = []
    total = {(r.scene, r.method): r.value for r in records if r.table == "time" and r.metric == "total"}
    for table, name, ylabel in (("relight_aligned", "pareto_relight.png", "relit PSNR, aligned (dB)"),
                                ("novel_view", "psnr_vs_time.png", "novel-view PSNR (dB)")):
        pts = [(f"{r.method} ({r.scene})", total[(r.scene, r.method)], r.value) for r in records
               if r.table == table and r.metric == "psnr" and r.value is not None and np.isfinite(r.value)
               and (total.get((r.scene, r.method)) or 0) > 0]
        if not pts:
            continue
        labels, secs, vals = zip(*pts)
        if name.startswith("pareto"):
            pareto_plot(folder / name, list(labels), list(secs), list(vals), ylabel,
                        title="speed / accuracy: relighting")
        else:
            curve_plot(folder / name, {lab: ([s], [v]) for lab, s, v in pts}, ylabel,
                       title="novel-view PSNR vs wall time of the chain")
        made.append(name)
    return made
