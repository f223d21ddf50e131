"""Result tables in the supplementary's layout, and their files.

For every table and metric, one block: rows = methods, columns = scenes + ``Avg`` (the
arithmetic mean over the scenes; "n/a" unless the method has a value on every scene, so an Avg
always averages the same scenes for every method, as the paper's do). Methods and scenes keep
the order in which their first record appears; tables follow ``records.TABLES`` (per-probe
relighting tables after the all-probe one, probes in order of appearance).

Files: ``write_markdown`` (human), ``write_csv`` / ``read_csv`` and ``write_json`` /
``read_json`` (machine: one record per scene x method x table x metric; ``read_*`` gives back
exactly the records written); ``write_report`` writes all three.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from pathlib import Path

from ltcli.errors import LtraceError
from ltcli.evaluation.records import TABLES, Record, metric_info, table_title
from ltcli.io.images import atomic_path

AVG = "Avg"
CSV_FIELDS = ("scene", "method", "table", "metric", "value", "note", "n")
JSON_FORMAT = "ltrace/eval-records"
JSON_VERSION = 1


def _ordered(values: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(values))


def table_order(records: list[Record]) -> list[str]:
    """Table keys present, in ``TABLES`` order; per-probe ``base:probe`` right after ``base``."""
    present = _ordered(r.table for r in records)
    order = []
    for base in list(TABLES) + [t for t in present if t.partition(":")[0] not in TABLES]:
        order += [t for t in present if t == base]
        order += [t for t in present if t.partition(":")[0] == base and t != base]
    return _ordered(order)


def pivot(records: list[Record], table: str, metric: str) -> tuple[list[str], list[str], dict[tuple[str, str], float | None]]:
    """(methods, scenes, {(method, scene): value}) of one table and metric; Avg is a column."""
    sel = [r for r in records if r.table == table and r.metric == metric]
    methods = _ordered(r.method for r in sel)
    scenes = _ordered(r.scene for r in sel)
    cells: dict[tuple[str, str], float | None] = {}
    for r in sel:
        if (r.method, r.scene) in cells:
            raise LtraceError(f"two records for {r.scene} / {r.method} / {table} / {metric}")
        cells[(r.method, r.scene)] = r.value
    for m in methods:
        vals = [cells.get((m, s)) for s in scenes]
        cells[(m, AVG)] = None if any(v is None for v in vals) else sum(vals) / len(vals)  # type: ignore[arg-type]
    return methods, scenes + [AVG], cells


def _fmt(v: float | None, fmt: str) -> str:
    if v is None:
        return "n/a"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return fmt.format(v)


def to_markdown(records: list[Record], title: str = "ltrace evaluation") -> str:
    """All tables as markdown (see module docstring), with the n/a reasons listed under a block."""
    lines = [f"# {title}", ""]
    for table in table_order(records):
        lines += [f"## {table_title(table)}", ""]
        for metric in _ordered(r.metric for r in records if r.table == table):
            info = metric_info(table, metric)
            methods, cols, cells = pivot(records, table, metric)
            arrow = "↑" if info.higher_is_better else "↓"
            lines += [f"**{info.label}{arrow}**", "",
                      "| Method | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
            for m in methods:
                lines.append(f"| {m} | " + " | ".join(_fmt(cells.get((m, c)), info.fmt) for c in cols) + " |")
            lines.append("")
            missing = [r for r in records if r.table == table and r.metric == metric and r.value is None and r.note]
            for note in _ordered(r.note for r in missing):
                who = ", ".join(_ordered(f"{r.scene} / {r.method}" for r in missing if r.note == note))
                lines += [f"n/a ({who}): {note.removeprefix('n/a: ')}", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_markdown(path: str | Path, records: list[Record], title: str = "ltrace evaluation") -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(to_markdown(records, title), encoding="utf-8")


def _value_str(v: float | None) -> str:
    return "" if v is None else repr(float(v))


def write_csv(path: str | Path, records: list[Record]) -> None:
    """One row per record, columns ``CSV_FIELDS``; values in full precision (repr), n/a empty."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for r in records:
            w.writerow([r.scene, r.method, r.table, r.metric, _value_str(r.value), r.note, r.n])


def read_csv(path: str | Path) -> list[Record]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return [Record.from_dict(row) for row in rows]


def write_json(path: str | Path, records: list[Record], extra: dict | None = None) -> None:
    """``{"format", "version", "records": [...], **extra}``; inf is written as the string "inf"."""
    def enc(r: Record) -> dict:
        d = r.to_dict()
        if d["value"] is not None and math.isinf(d["value"]):
            d["value"] = "inf" if d["value"] > 0 else "-inf"
        return d

    doc = {"format": JSON_FORMAT, "version": JSON_VERSION, **(extra or {}), "records": [enc(r) for r in records]}
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def read_json(path: str | Path) -> list[Record]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise LtraceError(f"cannot read evaluation JSON {path}: {type(exc).__name__}") from None
    if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT:
        raise LtraceError(f"{path}: not an ltrace evaluation JSON (format {JSON_FORMAT})")
    if doc.get("version", 0) > JSON_VERSION:
        raise LtraceError(f"{path}: evaluation JSON v{doc.get('version')} is newer than this ltrace reads (v{JSON_VERSION})")
    return [Record.from_dict(d) for d in doc["records"]]


def write_report(folder: str | Path, records: list[Record], title: str = "ltrace evaluation",
                 extra: dict | None = None) -> list[Path]:
    """``tables.md``, ``tables.csv`` and ``records.json`` in ``folder`` (records of one or many
    scenes: concatenating several scenes' records gives the multi-scene tables with Avg)."""
    folder = Path(folder)
    paths = [folder / "tables.md", folder / "tables.csv", folder / "records.json"]
    write_markdown(paths[0], records, title)
    write_csv(paths[1], records)
    write_json(paths[2], records, extra)
    return paths
