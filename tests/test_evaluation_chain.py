"""``ltrace eval-chain`` (``make eval``): the whole chain at ``--quick`` size on a tiny built-in
scene, both visibility branches side by side on one fitted surface, and the report it writes."""

import json
import math
from dataclasses import replace

import pytest

from ltcli.evaluation import chain as ch
from ltcli.evaluation import tables
from ltcli.evaluation.records import Record
from ltcli.paths import data_root
from ltcli.workspace import Workspace
from stages import evaluate, extract_mesh, factorize, fit_surface, ingest, relight, visibility

PROBES = data_root() / "probes" / "blender_studiolights"
STAGES = {"ingest": ingest.run, "fit-surface": fit_surface.run, "extract-mesh": extract_mesh.run,
          "visibility": visibility.run, "factorize": factorize.run, "relight": relight.run, "evaluate": evaluate.run}


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.skipif(not PROBES.is_dir(), reason="needs $LTRACE_DATA/probes/blender_studiolights")
def test_quick_chain_runs_both_branches_and_writes_the_report(tmp_path):
    # lego is left out here (its NeuS-only evaluate is covered in test_evaluate_stage)
    size = replace(ch.QUICK, lego=None).resolved(data_root())
    runs, out = tmp_path / "runs", tmp_path / "reports"
    lines: list[str] = []
    machine = ch.run_chain(size, runs, out, STAGES, "ltrace eval-chain --quick --no-lego", log=lines.append)
    assert machine["complete"] and machine["done"] == ["blocks"] and machine["wall_s"] > 0
    recs = tables.read_json(out / "records.json")
    ws = Workspace(runs / "blocks")
    ev = ws.latest_current("eval")
    assert recs == tables.read_json(ev.file("records.json"))          # the report merges the scene's records
    # two visibility versions -> two factors -> two relights, all current side by side (same params
    # of factorize / relight, different upstream versions)
    for stage in ("visibility", "factors", "relight"):
        vers = ws.versions(stage)
        assert len(vers) == 2 and all(ws.state(a) == "current" for a in vers), stage
    methods = {a.params["method"] for a in ws.versions("visibility")}
    assert methods == {"ltrace", "volume"}
    get = {(r.method, r.table, r.metric): r.value for r in recs}
    probes = sorted(p.stem for p in ch.probe_files(PROBES))
    for m in ("Ours, LT", "Ours, VI"):
        assert math.isfinite(get[(m, "relight_aligned", "psnr")])
        assert all(math.isfinite(get[(m, f"relight_aligned:{p}", "psnr")]) for p in probes)
        assert 0.0 <= get[(m, "visibility", "agreement")] <= 1.0
        assert get[(m, "time", "visibility")] > 0
    assert ("NeuS", "novel_view", "psnr") in get and ("Ours", "geometry", "chamfer_l1") in get
    summary = (out / "SUMMARY.md").read_text()
    for text in ("Novel view synthesis", "Albedo (per-channel aligned)", "Relighting (per-channel aligned)",
                 "| Method | blocks | Avg |", "Relit PSNR per probe", "| blocks / Ours, VI |", "visibility-vi"):
        assert text in summary, text
    assert {p.name for p in (out / "sheets").iterdir()} == {"blocks_lt.png", "blocks_vi.png"}
    assert (out / "plots" / "pareto_visibility.png").is_file() and (out / "plots" / "fit_psnr_vs_time.png").is_file()
    timing = json.loads((out / "timing.json").read_text())
    assert [s["step"] for s in timing["steps"]][:3] == ["ingest", "fit-surface", "extract-mesh"]
    assert len(lines) == len(timing["steps"]) + 1
    # a rerun is all cache hits and rewrites the same tables
    ch.run_chain(size, runs, out, STAGES, "rerun", log=lines.append)
    again = json.loads((out / "timing.json").read_text())["steps"]
    assert all(s["cached"] for s in again) and tables.read_json(out / "records.json") == recs


def test_probe_table_rows_scene_method_columns_probes_and_mean():
    recs = [Record("a", "LT", "relight_aligned:city", "psnr", 20.0), Record("a", "LT", "relight_aligned:night", "psnr", 30.0),
            Record("a", "VI", "relight_aligned:city", "psnr", 22.0), Record("a", "VI", "relight_aligned:night", "psnr", None),
            Record("a", "LT", "relight_aligned", "psnr", 25.0)]
    md = ch.probe_table(recs).splitlines()
    assert md[0] == "| Scene / method | city | night | mean |"
    assert md[2] == "| a / LT | 20.00 | 30.00 | 25.00 |" and md[3] == "| a / VI | 22.00 | n/a | n/a |"
    assert ch.probe_table([]) == ""


def test_chain_sizes_are_checked_before_anything_runs(tmp_path):
    from ltcli.errors import LtraceError

    with pytest.raises(LtraceError, match="unknown built-in scene"):
        ch.run_chain(replace(ch.QUICK, scenes=("teapot",), probes=str(tmp_path)), tmp_path / "r", tmp_path / "o", {}, "x")
    with pytest.raises(LtraceError, match="no .exr/.hdr probes"):
        ch.run_chain(replace(ch.QUICK, probes=str(tmp_path)), tmp_path / "r", tmp_path / "o", {}, "x")
    assert not (tmp_path / "o").exists() and not (tmp_path / "r").exists()
