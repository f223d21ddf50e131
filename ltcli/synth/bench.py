"""``ltrace bench synth``: wall time of a full synthetic dataset per Mitsuba variant.

Each variant runs in its own child process (``mi.set_variant`` is process-global, and the llvm
variant is only used where the child-process probe says it works). Run as a module, this file
is that child: ``python -m ltcli.synth.bench RESULT.json OUT OPTIONS_JSON``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from rich.console import Console
from rich.table import Table

from ltcli.errors import LtraceError
from ltcli.synth.variant import llvm_works
from ltcli.synth.writer import SynthOptions, synthesize
from ltcli.paths import data_root

TARGET_S = 300.0


def default_probe_dir() -> Path | None:
    """``$LTRACE_DATA/probes/blender_studiolights`` (default data root ``../shared/data``), if present."""
    root = data_root()
    d = root / "probes" / "blender_studiolights"
    return d if d.is_dir() else None


def _run_variant(variant: str, options: SynthOptions) -> dict:
    with tempfile.TemporaryDirectory(prefix="ltrace-bench-synth-") as tmp:
        result = Path(tmp) / "result.json"
        env = dict(os.environ, LTRACE_MI_VARIANT=variant)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "ltcli.synth.bench", str(result), str(Path(tmp) / "out"),
                               json.dumps(asdict(options))], env=env)
        wall = time.perf_counter() - t0
        if proc.returncode != 0 or not result.is_file():
            return {"variant": variant, "error": f"exit code {proc.returncode}", "wall": wall}
        return {**json.loads(result.read_text()), "wall": wall}


def bench_synth(*, scene: str, views: int, eval_views: int, res: int, spp: int,
                test_probes: Path | None) -> list[dict]:
    """Synthesize the same dataset with each available variant and print a table; returns the rows."""
    probe_dir = test_probes if test_probes is not None else default_probe_dir()
    if probe_dir is not None and not Path(probe_dir).is_dir():
        raise LtraceError(f"--test-probes {probe_dir}: not a folder")
    options = SynthOptions(scene=scene, views=views, eval_views=eval_views, res=res, spp=spp,
                           test_probes=None if probe_dir is None else str(probe_dir))
    variants = (["llvm_ad_rgb"] if llvm_works() else []) + ["scalar_rgb"]
    rows = [_run_variant(v, options) for v in variants]
    n_probes = len(rows[0].get("test_probes", [])) if rows else 0
    table = Table(title=f"ltrace bench synth: {scene}, {views} train + {eval_views} val + {eval_views} test views, "
                        f"{res}x{res}, {spp} spp, {n_probes} test probes, 4 OLAT; seconds (target <= {TARGET_S:.0f} s)")
    for col in ("variant", "renders", "wall s", "setup", "train", "relit", "OLAT", "ms/render", "target"):
        table.add_column(col, justify="right")
    for r in rows:
        if "error" in r:
            table.add_row(r["variant"], "-", f"{r['wall']:.1f}", "", "", "", "", "", r["error"])
            continue
        t = r["timings_s"]
        renders = views + 2 * eval_views * (1 + n_probes + len(r["olat"]))
        render_s = t["train_probe"] + t.get("test_probes", 0.0) + t.get("olat", 0.0)
        table.add_row(r["variant"], str(renders), f"{r['wall']:.1f}", f"{t['setup']:.1f}", f"{t['train_probe']:.1f}",
                      f"{t.get('test_probes', 0.0):.1f}", f"{t.get('olat', 0.0):.1f}",
                      f"{1000 * render_s / renders:.0f}", "ok" if r["wall"] <= TARGET_S else "over")
    Console().print(table)
    if probe_dir is None:
        Console().print("note: no test probes found (set LTRACE_DATA or pass --test-probes)")
    return rows


def _child(result: str, out: str, options_json: str) -> None:
    folder = synthesize(Path(out), SynthOptions(**json.loads(options_json)), force=True)
    Path(result).write_text((folder / "synth.json").read_text())


if __name__ == "__main__":
    _child(*sys.argv[1:4])
