"""Workspace contract: atomic commits, cache hits, staleness, locks, schema validation."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import ltcli.workspace as wsmod
from ltcli.errors import LtraceError
from ltcli.workspace import Workspace

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def schema_dir(tmp_path, monkeypatch):
    """Real envelope schema + minimal per-stage schemas (the stage owners ship the real ones)."""
    d = tmp_path / "schemas"
    d.mkdir()
    shutil.copy(REPO / "schemas" / "artifact.v1.json", d)
    for stage in wsmod.STAGES:
        (d / f"{stage}.v1.json").write_text(json.dumps({
            "type": "object",
            "properties": {"params": {"type": "object", "properties": {"n": {"type": "integer"}}}},
        }))
    monkeypatch.setattr(wsmod, "SCHEMA_DIR", d)
    wsmod._schema.cache_clear()
    yield d
    wsmod._schema.cache_clear()


def make(ws, stage, params, inputs=None, sources=None, force=False, payload=b"x"):
    with ws.open_run(stage, params, inputs or {}, sources=sources, force=force) as run:
        if run.cached is not None:
            return run.cached, True
        (run.dir / "data.bin").write_bytes(payload)
        run.metrics["m"] = 1.5
    return run.artifact, False


def test_commit_writes_manifest_with_hashed_outputs(tmp_path):
    ws = Workspace(tmp_path / "w")
    art, cached = make(ws, "dataset", {"n": 1}, payload=b"hello")
    assert not cached and art.version == "v001"
    m = json.loads((art.path / "manifest.json").read_text())
    assert m["outputs"] == [{"path": "data.bin", "size": 5,
                             "sha256": "2cf24dba5fb0a30e26e83b2ac5b9e29e1b161e5c1fa7425e73043362938b9824"}]
    assert m["schema"] == {"id": "ltrace/dataset", "version": 1}
    assert m["metrics"] == {"m": 1.5} and m["timings"]["total"] >= 0 and m["threads"] >= 1
    assert "numpy" in m["libraries"] or "python" in m["libraries"]
    assert Workspace.is_workspace(ws.root)


def test_cache_hit_and_force(tmp_path):
    ws = Workspace(tmp_path / "w")
    a, _ = make(ws, "dataset", {"n": 1})
    b, cached = make(ws, "dataset", {"n": 1})
    assert cached and b.path == a.path
    c, cached = make(ws, "dataset", {"n": 2})
    assert not cached and c.version == "v002"
    d, cached = make(ws, "dataset", {"n": 1}, force=True)
    assert not cached and d.version == "v003"
    # the forced rerun supersedes v001 (same params); v002 (other params) stays current
    assert ws.state(a) == "superseded" and ws.state(c) == "current" and ws.state(d) == "current"


def test_changed_source_makes_downstream_stale(tmp_path):
    ws = Workspace(tmp_path / "w")
    ds1, _ = make(ws, "dataset", {"n": 1}, sources={"folder": "aaa"})
    surf, _ = make(ws, "surface", {"n": 1}, inputs={"dataset": ds1})
    assert ws.state(surf) == "current"
    assert make(ws, "surface", {"n": 1}, inputs={"dataset": ds1})[1]  # cache hit
    ds2, cached = make(ws, "dataset", {"n": 1}, sources={"folder": "bbb"})  # data changed on disk
    assert not cached
    assert ws.state(ds1) == "superseded" and ws.state(surf) == "stale"
    assert ws.resolve_input("dataset").version == ds2.version
    assert ws.resolve_input("dataset", "dataset/v001").version == "v001"
    with pytest.raises(LtraceError, match="no current surface"):
        ws.resolve_input("surface")
    rows = {(r["stage"], r["version"]): r["state"] for r in ws.status()}
    assert rows[("surface", "v001")] == "stale" and rows[("mesh", None)] == "missing"


def test_modified_input_manifest_is_detected(tmp_path):
    ws = Workspace(tmp_path / "w")
    ds, _ = make(ws, "dataset", {"n": 1})
    surf, _ = make(ws, "surface", {"n": 1}, inputs={"dataset": ds})
    mpath = ds.path / "manifest.json"
    m = json.loads(mpath.read_text())
    m["metrics"]["m"] = 99.0
    mpath.write_text(json.dumps(m))
    assert ws.state(surf) == "stale"


def test_exception_leaves_nothing(tmp_path):
    ws = Workspace(tmp_path / "w")
    with pytest.raises(RuntimeError):
        with ws.open_run("dataset", {"n": 1}) as run:
            (run.dir / "half.bin").write_bytes(b"partial")
            raise RuntimeError("boom")
    assert ws.versions("dataset") == []
    assert list((ws.root / "dataset").iterdir()) == []  # no temp folder, no lock


def test_future_and_unknown_schema_versions_are_one_line_errors(tmp_path):
    ws = Workspace(tmp_path / "w")
    art, _ = make(ws, "dataset", {"n": 1})
    mpath = art.path / "manifest.json"
    m = json.loads(mpath.read_text())
    m["schema"]["version"] = 7
    mpath.write_text(json.dumps(m))
    with pytest.raises(LtraceError, match=r"v7 is newer than this ltrace reads \(v1\)"):
        ws.versions("dataset")
    m["schema"] = {"id": "ltrace/teleport", "version": 1}
    mpath.write_text(json.dumps(m))
    with pytest.raises(LtraceError, match="unknown artifact schema"):
        ws.get("dataset", "v001")
    mpath.write_text("{ not json")
    with pytest.raises(LtraceError, match="unreadable manifest"):
        ws.get("dataset", "v001")


def test_manifest_failing_its_stage_schema_is_refused(tmp_path):
    ws = Workspace(tmp_path / "w")
    with pytest.raises(LtraceError, match="invalid against dataset.v1.json at params/n"):
        make(ws, "dataset", {"n": "not an int"})
    assert ws.versions("dataset") == []


def test_second_concurrent_run_is_refused_and_dead_lock_is_taken_over(tmp_path):
    ws = Workspace(tmp_path / "w")
    with ws.open_run("dataset", {"n": 1}) as run:
        with pytest.raises(LtraceError, match="another ltrace run .* is writing dataset"):
            with ws.open_run("dataset", {"n": 2}):
                pass
        (run.dir / "a").write_bytes(b"1")
    # a lock left by a process that no longer exists is stale
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock = ws.root / "dataset" / ".lock"
    import socket
    lock.write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": "x"}))
    art, cached = make(ws, "dataset", {"n": 3})
    assert not cached and art.version == "v002" and not lock.exists()


def test_kill_9_during_write_leaves_no_complete_artifact(tmp_path, schema_dir):
    root = tmp_path / "w"
    script = textwrap.dedent(f"""
        import time, ltcli.workspace as w
        from pathlib import Path
        w.SCHEMA_DIR = Path({str(schema_dir)!r})
        ws = w.Workspace(Path({str(root)!r}))
        with ws.open_run("dataset", {{"n": 1}}) as run:
            (run.dir / "big.bin").write_bytes(b"0" * 1000)
            print("writing", flush=True)
            time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "writing"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    ws = Workspace(root)
    assert ws.versions("dataset") == []
    assert list((root / "dataset").glob(".tmp-*"))  # the half-written temp folder is not an artifact
    art, cached = make(ws, "dataset", {"n": 1})  # the next run cleans up and commits
    assert not cached and art.version == "v001" and not list((root / "dataset").glob(".tmp-*"))


def test_current_workspace_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("LTRACE_RUNS", str(tmp_path / "runs"))
    with pytest.raises(LtraceError, match="no current workspace"):
        wsmod.get_current()
    ws = Workspace(tmp_path / "runs" / "lego")
    ws.ensure()
    wsmod.set_current(ws)
    assert wsmod.get_current().root == ws.root.resolve()
