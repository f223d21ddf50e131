"""Evaluation records: one number for one scene x method x table x metric.

Tables (``TABLES``; the supplementary's Tables 1-3 are ``novel_view``, ``albedo_aligned`` and
``relight_aligned``): ``novel_view`` (re-rendered test views under the learned light),
``albedo_raw`` / ``albedo_aligned``, ``relight_raw`` / ``relight_aligned`` (all probes together:
the mean over views x probes) and per probe ``relight_raw:<probe>`` / ``relight_aligned:<probe>``,
``geometry`` (mesh vs ground-truth mesh), ``visibility`` (vs exact ray casting on the GT mesh),
``time`` (wall seconds per stage; metric = stage name).

``value`` is None when the number does not exist (``note`` says why, e.g. LPIPS weights absent);
``n`` is how many items (views, images, rays) the value averages.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from ltcli.errors import LtraceError

TABLES: dict[str, str] = {
    "novel_view": "Novel view synthesis",
    "albedo_raw": "Albedo (raw)",
    "albedo_aligned": "Albedo (per-channel aligned)",
    "relight_raw": "Relighting (raw)",
    "relight_aligned": "Relighting (per-channel aligned)",
    "geometry": "Geometry",
    "visibility": "Light visibility",
    "time": "Time per stage (s)",
}


@dataclass(frozen=True)
class MetricInfo:
    label: str
    higher_is_better: bool
    fmt: str


METRICS: dict[str, MetricInfo] = {
    "psnr": MetricInfo("PSNR", True, "{:.3f}"),
    "ssim": MetricInfo("SSIM", True, "{:.3f}"),
    "lpips": MetricInfo("LPIPS", False, "{:.3f}"),
    "chamfer_l1": MetricInfo("Chamfer-L1", False, "{:.4f}"),
    "normal_consistency": MetricInfo("Normal consistency", True, "{:.3f}"),
    "fscore": MetricInfo("F-score", True, "{:.3f}"),
    "agreement": MetricInfo("Agreement", True, "{:.4f}"),
    "false_shadow": MetricInfo("False shadow", False, "{:.4f}"),
    "false_light": MetricInfo("False light", False, "{:.4f}"),
}
TIME_INFO = MetricInfo("s", False, "{:.1f}")


def metric_info(table: str, metric: str) -> MetricInfo:
    """Label, direction and format of a metric (every ``time`` metric is seconds, lower better)."""
    if table == "time":
        return MetricInfo(f"{metric} (s)", False, TIME_INFO.fmt)
    return METRICS.get(metric, MetricInfo(metric, True, "{:.4g}"))


def table_title(table: str) -> str:
    """Human title of a table key; per-probe keys ``relight_aligned:city`` -> '... -- city'."""
    base, _, probe = table.partition(":")
    title = TABLES.get(base, base)
    return f"{title} -- {probe}" if probe else title


@dataclass(frozen=True)
class Record:
    scene: str
    method: str
    table: str
    metric: str
    value: float | None
    note: str = ""
    n: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Record":
        try:
            v = d["value"]
            return Record(scene=str(d["scene"]), method=str(d["method"]), table=str(d["table"]),
                          metric=str(d["metric"]), value=None if v is None or v == "" else float(v),
                          note=str(d.get("note") or ""), n=int(d.get("n") or 0))
        except (KeyError, TypeError, ValueError) as exc:
            raise LtraceError(f"not an evaluation record ({type(exc).__name__}: {exc})") from None
