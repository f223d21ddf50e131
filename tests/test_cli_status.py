"""`ltrace status` and one-line errors, through the real console script."""

import json
import subprocess
import sys
from pathlib import Path

from ltcli.workspace import Workspace

LTRACE = [sys.executable, "-m", "ltcli.cli"]


def run(args, cwd, env_runs):
    import os
    env = dict(os.environ, LTRACE_RUNS=str(env_runs))
    return subprocess.run(LTRACE + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_status_without_workspace_is_one_line_error(tmp_path):
    r = run(["status"], tmp_path, tmp_path / "runs")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("error: no current workspace")
    assert "Traceback" not in r.stderr


def test_status_json_lists_missing_stages(tmp_path):
    ws = Workspace(tmp_path / "w")
    ws.ensure()
    r = run(["status", str(ws.root), "--json"], tmp_path, tmp_path / "runs")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["artifacts"]
    assert {row["stage"] for row in rows} == {"dataset", "surface", "mesh", "visibility", "factors",
                                              "relight", "eval"}
    assert all(row["state"] == "missing" for row in rows)
    table = run(["status", str(ws.root)], tmp_path, tmp_path / "runs")
    assert table.returncode == 0 and "missing" in table.stdout


def test_status_of_a_plain_folder_is_refused(tmp_path):
    r = run(["status", str(tmp_path)], tmp_path, tmp_path / "runs")
    assert r.returncode == 2 and "is not an ltrace workspace" in r.stderr


def test_help_lists_every_stage():
    # every pipeline stage plus run and status
    r = subprocess.run(LTRACE + ["--help"], capture_output=True, text=True, timeout=120)
    for stage in ("ingest", "fit-surface", "extract-mesh", "visibility", "factorize", "relight",
                  "evaluate", "run", "status"):
        assert stage in r.stdout


def test_bench_fit_surface_refuses_a_set_for_another_stage_in_one_line(tmp_path):
    r = run(["bench", "fit-surface", "--set", "extract-mesh.resolution=64"], tmp_path, tmp_path / "runs")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip() == "error: bench fit-surface: --set takes fit-surface.KEY=VALUE only"
