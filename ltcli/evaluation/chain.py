"""The evaluation chain behind ``make eval`` (``ltrace eval-chain``): every built-in scene through
the whole pipeline with L-Tracing ("Ours, LT") and volume-integration ("Ours, VI") visibility side
by side, novel-view synthesis on lego, and one merged report.

Per built-in scene (workspace ``<runs>/<scene>``): ingest ``builtin:<scene>?...`` (synthesized
once into the built-in cache, relit ground truth under every probe of ``probes``), fit-surface,
extract-mesh, then two branches on the same fitted surface -- visibility (``method`` ltrace at
``lt_iters`` steps / volume), factorize ``--from`` that visibility, relight ``--from`` those
factors under every probe -- and one evaluate of both relight versions (side-by-side workspace
versions, see ``ltcli.workspace``). Lego (workspace ``<runs>/lego``): ingest at
``lego_downscale``, fit-surface, evaluate (the NeuS row of the novel-view table; lego has no
albedo or relit ground truth).

Stages are injected (``StageFns``: stage name -> ``run(ws, params)``) so this module, like every
``ltcli`` module, does not import ``stages``; the CLI passes them in.

Report (``out``, replaced as a whole after every scene: built in a temp folder beside it and
renamed, so a chain stopped part way leaves the report of the scenes it finished, marked partial):
``tables.md`` / ``tables.csv`` / ``records.json`` (every record of every scene,
``ltcli.evaluation.tables``), ``SUMMARY.md`` (machine, sizes, wall and CPU time, the
supplementary's Tables 1-3 plus relit PSNR per probe, visibility, geometry and time),
``timing.json`` (per scene and step: wall s, process CPU s, cached, 1-min load average),
``plots/`` (``pareto_relight.png``, ``pareto_visibility.png``, ``fit_psnr_vs_time.png``) and
``sheets/<scene>_<lt|vi>.png`` (the relight contact sheets).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from ltcli.errors import LtraceError
from ltcli.evaluation import plots, tables
from ltcli.evaluation.records import Record
from ltcli.workspace import Artifact, Workspace

StageFns = dict[str, Callable[[Workspace, dict], Artifact]]
BUILTIN_SCENES = ("blocks", "thin", "glossy")
BRANCHES = (("lt", "ltrace"), ("vi", "volume"))
SUMMARY_TABLES = ("novel_view", "albedo_aligned", "relight_aligned")


@dataclass(frozen=True)
class ChainSize:
    """Every size knob of the chain (all explicit CLI options of ``ltrace eval-chain``).

    Built-in scenes: ``views`` train views (+ ``eval_views`` val and test views each) rendered at
    ``res`` px with ``spp`` samples; NeuS ``surface_iters`` steps (fast preset); marching cubes at
    ``mesh_res``^3 (SDF grid ``grid_res``^3); visibility on every ``vis_every``-th train view (the
    factorization's samples) at 1/``vis_downscale`` resolution, L-Tracing at
    ``lt_iters`` steps; factorize ``factorize_iters`` steps; relight every probe of ``probes`` (a
    folder of EXR/HDR lat-long probes) at ``relight_res`` px (the ground truth is block-averaged to
    it; None: the dataset size). ``threads``: torch CPU threads (1 avoids oversubscription on a
    shared CPU: a 60-step fit took 72 s with 1 thread and over 300 s with 2 at load 10). Lego: ``lego`` (a NeRF-synthetic
    folder, None to skip) at 1/``lego_downscale`` (400 px -> 100 px at 4), ``lego_views`` train
    views, ``lego_iters`` steps, ``lego_test_views`` test views scored."""

    scenes: tuple[str, ...] = BUILTIN_SCENES
    views: int = 40
    eval_views: int = 2
    res: int = 64
    spp: int = 16
    surface_iters: int = 800
    mesh_res: int = 96
    grid_res: int = 64
    vis_every: int = 6
    vis_downscale: int = 2
    relight_res: int | None = 32
    lt_iters: int = 20
    factorize_iters: int = 300
    probes: str = ""
    lego: str | None = ""
    lego_downscale: int = 4
    lego_views: int = 30
    lego_iters: int = 400
    lego_test_views: int = 4
    lpips: str = "alex"
    threads: int = 1

    def resolved(self, data: Path) -> "ChainSize":
        """Empty ``probes`` / ``lego`` filled from the data root (``$LTRACE_DATA``)."""
        probes = self.probes or str(data / "probes" / "blender_studiolights")
        lego = self.lego if self.lego != "" else str(data / "multiview" / "nerf_synthetic_lego_400")
        return replace(self, probes=probes, lego=lego)

    def validate(self) -> None:
        for s in self.scenes:
            if s not in BUILTIN_SCENES:
                raise LtraceError(f"eval-chain: unknown built-in scene {s!r} (choose from {', '.join(BUILTIN_SCENES)})")
        ints = {k: v for k, v in asdict(self).items() if isinstance(v, int)}
        bad = [k for k, v in ints.items() if v < 1]
        if bad:
            raise LtraceError(f"eval-chain: sizes must be >= 1 ({', '.join(bad)})")
        if not Path(self.probes).is_dir() or not probe_files(Path(self.probes)):
            raise LtraceError(f"eval-chain: no .exr/.hdr probes in {self.probes}")
        if self.lego is not None and not Path(self.lego).is_dir():
            raise LtraceError(f"eval-chain: lego dataset {self.lego} not found (set LTRACE_DATA, or --no-lego)")


FULL = ChainSize()
QUICK = ChainSize(scenes=("blocks",), views=8, eval_views=1, res=16, spp=4, surface_iters=10, mesh_res=24,
                  grid_res=16, vis_every=4, vis_downscale=2, relight_res=None, factorize_iters=10, lego_downscale=25, lego_views=4,
                  lego_iters=10, lego_test_views=1, lpips="none")


def probe_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in (".exr", ".hdr"))


@dataclass
class Step:
    """One stage call of the chain: what ran, how long (wall and this process's CPU seconds,
    all threads), whether it was a cache hit, the 1-minute load average when it ended, and the
    artifact's own wall seconds when it was made (``made_s``: the manifest's total; for a cache
    hit, the time of the earlier run that made it)."""

    scene: str
    step: str
    ref: str
    wall_s: float
    cpu_s: float
    cached: bool
    load1: float
    made_s: float


class Chain:
    """Runs the chain; ``log(line)`` reports progress (one line per step)."""

    def __init__(self, size: ChainSize, runs: Path, stages: StageFns, log: Callable[[str], None] = print):
        self.size, self.runs, self.stages, self.log = size, Path(runs), stages, log
        self.steps: list[Step] = []

    def _call(self, scene: str, step: str, stage: str, ws: Workspace, params: dict) -> Artifact:
        out_stage = {"ingest": "dataset", "fit-surface": "surface", "extract-mesh": "mesh", "factorize": "factors",
                     "evaluate": "eval"}.get(stage, stage)
        before = {a.ref for a in ws.versions(out_stage)} if Workspace.is_workspace(ws.root) else set()
        w0, c0 = time.perf_counter(), time.process_time()
        art = self.stages[stage](ws, params)
        st = Step(scene, step, art.ref, time.perf_counter() - w0, time.process_time() - c0, art.ref in before,
                  os.getloadavg()[0], float(art.manifest["timings"].get("total", 0.0)))
        self.steps.append(st)
        self.log(f"{scene:>7} {step:<16} {art.ref:<14} {'cached' if st.cached else f'{st.wall_s:7.1f} s wall'}"
                 f"  {st.cpu_s:7.1f} s CPU  load {st.load1:.1f}")
        return art

    def builtin_scene(self, scene: str) -> tuple[Artifact, dict[str, Artifact]]:
        """One built-in scene, both branches; returns (eval artifact, {branch: relight artifact})."""
        z = self.size
        ws = Workspace(self.runs / scene)
        src = (f"builtin:{scene}?views={z.views}&eval_views={z.eval_views}&res={z.res}&spp={z.spp}"
               f"&test_probes={Path(z.probes).resolve()}")
        self._call(scene, "ingest", "ingest", ws, {"path": src})
        self._call(scene, "fit-surface", "fit-surface", ws, {"preset": "fast", "iters": z.surface_iters,
                                                               "progress": False})
        self._call(scene, "extract-mesh", "extract-mesh", ws, {"resolution": z.mesh_res,
                                                                 "grid_resolution": z.grid_res})
        probes = [str(p) for p in probe_files(Path(z.probes))]
        relights: dict[str, Artifact] = {}
        for branch, method in BRANCHES:
            vis_params = {"sdf": "surface", "views": "train", "method": method, "downscale": z.vis_downscale,
                          "shard": f"0/{z.vis_every}"}
            if method == "ltrace":
                vis_params["iters"] = z.lt_iters
            vis = self._call(scene, f"visibility-{branch}", "visibility", ws, vis_params)
            fac = self._call(scene, f"factorize-{branch}", "factorize", ws,
                             {"preset": "fast", "iters": z.factorize_iters, "from": vis.ref})
            relights[branch] = self._call(scene, f"relight-{branch}", "relight", ws,
                                          {"probes": probes, "from": fac.ref, "res": z.relight_res})
        ev = self._call(scene, "evaluate", "evaluate", ws,
                        {"lpips": z.lpips, "relight": [r.ref for r in relights.values()]})
        return ev, relights

    def lego(self) -> Artifact:
        z = self.size
        ws = Workspace(self.runs / "lego")
        self._call("lego", "ingest", "ingest", ws, {"path": str(z.lego), "downscale": z.lego_downscale,
                                                   "max_views": z.lego_views})
        self._call("lego", "fit-surface", "fit-surface", ws, {"preset": "fast", "iters": z.lego_iters,
                                                            "test_views": z.lego_test_views, "progress": False})
        return self._call("lego", "evaluate", "evaluate", ws, {"lpips": z.lpips})


def _surface_curves(runs: Path, scenes: list[str]) -> dict[str, tuple[list[float], list[float]]]:
    """Validation PSNR vs training wall seconds of each scene's newest surface (history.json)."""
    curves = {}
    for scene in scenes:
        ws = Workspace(runs / scene)
        surf = ws.latest_current("surface") if Workspace.is_workspace(ws.root) else None
        if surf is None or not (surf.path / "history.json").is_file():
            continue
        pts = [(h["wall_s"], h["val_psnr"]) for h in json.loads((surf.path / "history.json").read_text())
               if "val_psnr" in h and "wall_s" in h]
        if pts:
            curves[scene] = ([p[0] for p in pts], [p[1] for p in pts])
    return curves


def _visibility_pareto(path: Path, records: list[Record]) -> bool:
    """Visibility agreement vs visibility wall seconds, one point per scene x method."""
    secs = {(r.scene, r.method): r.value for r in records if r.table == "time" and r.metric == "visibility"}
    pts = [(f"{r.method} ({r.scene})", secs[(r.scene, r.method)], r.value) for r in records
           if r.table == "visibility" and r.metric == "agreement" and r.value is not None
           and (secs.get((r.scene, r.method)) or 0) > 0]
    if not pts:
        return False
    labels, s, v = zip(*pts)
    plots.pareto_plot(path, list(labels), list(s), list(v), "shadow-ray agreement with the GT mesh",
                      title="speed / accuracy: light visibility (L-Tracing vs volume)")
    return True


def probe_table(records: list[Record], table: str = "relight_aligned", metric: str = "psnr") -> str:
    """Markdown: rows = scene / method, columns = probes + mean (``<table>:<probe>`` records)."""
    sel = [r for r in records if r.table.startswith(table + ":") and r.metric == metric]
    if not sel:
        return ""
    probes = list(dict.fromkeys(r.table.partition(":")[2] for r in sel))
    rows = list(dict.fromkeys((r.scene, r.method) for r in sel))
    cell = {(r.scene, r.method, r.table.partition(":")[2]): r.value for r in sel}
    lines = ["| Scene / method | " + " | ".join(probes) + " | mean |", "|---|" + "---:|" * (len(probes) + 1)]
    for scene, method in rows:
        vals = [cell.get((scene, method, p)) for p in probes]
        mean = None if any(v is None for v in vals) else sum(vals) / len(vals)  # type: ignore[arg-type]
        fmt = [("n/a" if v is None else f"{v:.2f}") for v in vals + [mean]]
        lines.append(f"| {scene} / {method} | " + " | ".join(fmt) + " |")
    return "\n".join(lines) + "\n"


def _step_table(steps: list[Step]) -> str:
    lines = ["| scene | step | artifact | wall s | CPU s | cached | made in s | load (1 min) |",
             "|---|---|---|---:|---:|---|---:|---:|"]
    for s in steps:
        lines.append(f"| {s.scene} | {s.step} | {s.ref} | {s.wall_s:.1f} | {s.cpu_s:.1f} | "
                     f"{'yes' if s.cached else 'no'} | {s.made_s:.1f} | {s.load1:.1f} |")
    per_scene: dict[str, list[float]] = {}
    for s in steps:
        per_scene.setdefault(s.scene, [0.0, 0.0, 0.0])
        per_scene[s.scene][0] += s.wall_s
        per_scene[s.scene][1] += s.cpu_s
        per_scene[s.scene][2] += s.made_s
    lines += ["", "| scene | wall s (this run) | CPU s (this run) | made in s (every artifact, cached ones included) |",
              "|---|---:|---:|---:|"]
    lines += [f"| {k} | {w:.1f} | {c:.1f} | {m:.1f} |" for k, (w, c, m) in per_scene.items()]
    return "\n".join(lines) + "\n"


def summary_markdown(records: list[Record], steps: list[Step], size: ChainSize, machine: dict[str, Any]) -> str:
    """``SUMMARY.md``: how it ran, then the supplementary's Tables 1-3 and the extra tables."""
    m = machine
    head = [
        "# ltrace evaluation summary (`make eval`)", "",
        f"- command: `{m['command']}`",
        f"- machine: {m['cpus']} CPU cores, {m['platform']}, torch threads {m['torch_threads']}",
        f"- started {m['started']} UTC, wall time **{m['wall_s'] / 60:.1f} min** ({m['wall_s']:.0f} s), "
        f"process CPU {m['cpu_s']:.0f} s" + ("" if m["complete"] else
                                             f" -- **partial: finished {', '.join(m['done']) or 'nothing'}**"),
        f"- load average (1/5/15 min) at start {m['load_start']}, at end {m['load_end']} "
        "(other work on the machine slows every wall time)",
        f"- sizes: {json.dumps(asdict(size))}",
        "- methods: **Ours, LT** = L-Tracing visibility, **Ours, VI** = volume integration (NeuS opacity), "
        "both on the same fitted surface; **NeuS** = the fitted radiance field's own test renders",
        "- Avg is n/a for a method that lacks a scene (the Ours rows have no lego: lego is fitted for "
        "novel-view synthesis only, it has no albedo or relit ground truth)", "",
    ]
    keep = [r for r in records if r.table in SUMMARY_TABLES + ("visibility", "geometry")
            or (r.table == "time" and r.metric in ("visibility", "total"))]
    body = tables.to_markdown(keep, "Tables").split("\n", 2)[2]
    probe_md = probe_table(records)
    parts = head + ["Tables 1-3 of the supplementary: novel view synthesis, albedo (per-channel aligned), "
                    "relighting (per-channel aligned, mean over views x probes); then light visibility "
                    "(agreement of shadow rays with exact rays on the GT mesh), geometry and time.", "", body]
    if probe_md:
        parts += ["## Relit PSNR per probe (aligned, dB)", "", probe_md]
    parts += ["## Running time per step", "", _step_table(steps),
              "Plots: `plots/pareto_relight.png`, `plots/pareto_visibility.png`, `plots/fit_psnr_vs_time.png`; "
              "contact sheets: `sheets/`; every table: `tables.md` (CSV: `tables.csv`, records: `records.json`).", ""]
    return "\n".join(parts)


def run_chain(size: ChainSize, runs: Path, out: Path, stages: StageFns, command: str,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the chain and write the report folder ``out``; returns the machine/timing record."""
    size.validate()
    import torch

    torch.set_num_threads(size.threads)
    t0, c0 = time.perf_counter(), time.process_time()
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    load_start = "/".join(f"{x:.1f}" for x in os.getloadavg())
    chain = Chain(size, runs, stages, log)
    records: list[Record] = []
    sheets: dict[str, Path] = {}

    def report(done: list[str]) -> dict[str, Any]:
        machine = {"command": command, "cpus": os.cpu_count(), "platform": platform.platform(),
                   "torch_threads": torch.get_num_threads(), "started": started,
                   "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                   "load_start": load_start, "load_end": "/".join(f"{x:.1f}" for x in os.getloadavg()),
                   "done": done, "complete": len(done) == len(todo)}
        _write_report(out, records, chain.steps, size, machine, sheets, runs)
        return machine

    todo = list(size.scenes) + (["lego"] if size.lego is not None else [])
    done: list[str] = []
    for scene in todo:
        if scene == "lego":
            records += tables.read_json(chain.lego().file("records.json"))
        else:
            ev, relights = chain.builtin_scene(scene)
            records += tables.read_json(ev.file("records.json"))
            for branch, rel in relights.items():
                sheets[f"{scene}_{branch}.png"] = rel.file("contact_sheet.png")
        done.append(scene)
        machine = report(done)                  # after every scene: a killed chain keeps what it finished
    log(f"eval-chain: {machine['wall_s'] / 60:.1f} min wall, {machine['cpu_s']:.0f} s CPU; report in {out}")
    return machine


def _write_report(out: Path, records: list[Record], steps: list[Step], size: ChainSize, machine: dict,
                  sheets: dict[str, Path], runs: Path) -> None:
    """Everything into a temp folder beside ``out``, then swapped in (never half-written)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        extra = {"machine": machine, "size": asdict(size)}
        tables.write_report(tmp, records, "ltrace evaluation: built-in scenes + lego", extra)
        (tmp / "plots").mkdir()
        plots.report_plots(tmp / "plots", records)
        _visibility_pareto(tmp / "plots" / "pareto_visibility.png", records)
        curves = _surface_curves(runs, list(size.scenes) + (["lego"] if size.lego is not None else []))
        if curves:
            plots.curve_plot(tmp / "plots" / "fit_psnr_vs_time.png", curves, "validation PSNR (dB)",
                             title="fit-surface: PSNR vs training wall time")
        (tmp / "sheets").mkdir()
        for name, src in sheets.items():
            shutil.copyfile(src, tmp / "sheets" / name)
        (tmp / "timing.json").write_text(json.dumps({"machine": machine, "steps": [asdict(s) for s in steps]},
                                                    indent=1) + "\n")
        (tmp / "SUMMARY.md").write_text(summary_markdown(records, steps, size, machine), encoding="utf-8")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
    if out.exists():
        out.rename(old)
    tmp.rename(out)
    shutil.rmtree(old, ignore_errors=True)
