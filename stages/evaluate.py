"""``ltrace evaluate``: dataset ground truth + relight artifacts (+ mesh, visibility) -> an ``eval``
artifact of tables and plots.

Methods: one per relight artifact (default every current one), plus "NeuS" (the fitted
surface's own radiance-field test renders, novel views only; with no relight artifact, the newest
current surface alone, e.g. a dataset fitted for novel-view synthesis only), labelled by the visibility
method its factors were trained with, as the supplementary does ("Ours, LT" = L-Tracing,
"Ours, VI" = volume integration, "Ours, mesh" = mesh ray casting; the relight version is
appended when two share a label). Per method, on the relight's views (``ltcli.evaluation.scoring``):

- ``novel_view``: ``novel/<view>.exr`` (the learned light) vs the dataset image;
- ``albedo_raw`` / ``albedo_aligned``: ``albedo/<view>.exr`` vs ground-truth albedo;
- ``relight_*``: ``relit/<probe>/<view>.exr`` vs the ground-truth relit image of that probe name;
- ``time``: wall seconds (manifest ``timings.total``) of every artifact of the method's chain.

Predictions are composited on the dataset background with the ground-truth coverage as alpha
(the foreground mask); ground truth is block-averaged to the render size when relight ran at
``--res``. Per surface: ``geometry`` from the mesh artifact's metrics (Chamfer-L1, normal
consistency, F-score vs the GT mesh). Per method, ``visibility``: the relight artifact's
agreement of its shadow rays with exact rays on the GT mesh (``visibility_vs_reference``), else the
visibility artifact's own metrics when it reports them. A table is left out when its ground truth is absent.

Payload: ``tables.md``, ``tables.csv``, ``records.json`` (``ltcli.evaluation.tables``), and
``plots/pareto_relight.png`` (relit PSNR vs chain wall time, Pareto front), ``plots/psnr_vs_time.png``
(novel-view PSNR vs chain wall time). ``json`` (``--json FILE``) copies ``records.json`` to FILE.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli.dataset import Dataset, View
from ltcli.datasets.load import block_mean
from ltcli.errors import LtraceError
from ltcli.evaluation import plots, scoring, tables
from ltcli.evaluation.records import Record
from ltcli.io import exr
from ltcli.io.images import atomic_path
from ltcli.metrics.lpips import load_lpips
from ltcli.workspace import STAGES, Artifact, Workspace

DEFAULTS: dict[str, Any] = {"lpips": "alex", "relight": []}
LABELS = {"ltrace": "Ours, LT", "volume": "Ours, VI", "mesh": "Ours, mesh"}
GEOMETRY_KEYS = ("chamfer_l1", "normal_consistency", "fscore")
VISIBILITY_KEYS = ("agreement", "false_shadow", "false_light")


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"evaluate: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    if p["lpips"] not in ("alex", "vgg", "none"):
        raise LtraceError(f"--lpips must be alex, vgg or none; got {p['lpips']!r}")
    p["relight"] = sorted(r if r.startswith("relight/") else f"relight/{r}" for r in p["relight"])
    return p


def _chain(ws: Workspace, art: Artifact) -> dict[str, Artifact]:
    """Every artifact ``art`` was made from (and itself), by stage (the first found per stage)."""
    found: dict[str, Artifact] = {art.stage: art}
    queue = [art]
    while queue:
        a = queue.pop(0)
        for ref in a.inputs.values():
            st, ver = ref["ref"].split("/")
            if st not in found:
                found[st] = ws.get(st, ver)
                queue.append(found[st])
    return found


def _label(chain: dict[str, Artifact]) -> str:
    vis = chain.get("visibility")
    method = vis.params.get("method", "ltrace") if vis is not None else None
    return LABELS.get(method, "Ours") if method else "Ours"


def _gt_at(img: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Ground truth block-averaged to a render of ``shape`` (H, W[, C])."""
    if img.shape[:2] == shape[:2]:
        return img
    n = img.shape[1] // shape[1]
    out = block_mean(np.asarray(img, np.float32), n)
    if out.shape[:2] != shape[:2]:
        raise LtraceError(f"render of {shape[1]}x{shape[0]} is not the ground truth {img.shape[1]}x{img.shape[0]} / {n}")
    return out


Bucket = tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]


def _add(bucket: Bucket, pred: np.ndarray, gt: np.ndarray, alpha_full: np.ndarray, bg: np.ndarray,
         composite_gt: bool = False) -> None:
    """One (prediction, ground truth, mask) triple at the prediction's size, both on the background."""
    alpha = _gt_at(alpha_full, pred.shape)
    gt = _gt_at(gt, pred.shape)
    bucket[0].append(scoring.composite(pred, alpha, bg))
    bucket[1].append(scoring.composite(gt, alpha, bg) if composite_gt else gt)
    bucket[2].append(alpha)


def _progress() -> Progress:
    return Progress(TextColumn("[bold]evaluate[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), transient=True)


def _method_records(scene: str, method: str, rel: Artifact, ds: Dataset, lpips_net: str | None) -> list[Record]:
    """novel_view, albedo and relight records of one relight artifact."""
    views: list[View] = [ds.view(n) for n in rel.metrics["views"]]
    bg = ds.background
    probes = [q["name"] for q in rel.metrics["probes"]]
    nv: Bucket = ([], [], [])
    al: Bucket = ([], [], [])
    rl: dict[str, Bucket] = {}
    with _progress() as bar:
        task = bar.add_task(f"{method}: reading views", total=len(views))
        for v in views:
            alpha = v.alpha()
            _add(nv, exr.read_rgb_exr(rel.file(f"novel/{v.name}.exr")), v.rgb(), alpha, bg)
            gt_albedo = v.gt("albedo")
            if gt_albedo is not None:
                _add(al, exr.read_rgb_exr(rel.file(f"albedo/{v.name}.exr")), gt_albedo, alpha, bg, composite_gt=True)
            for probe in probes:
                gt = v.relit(probe)
                if gt is not None:
                    _add(rl.setdefault(probe, ([], [], [])), exr.read_rgb_exr(rel.file(f"relit/{probe}/{v.name}.exr")),
                         gt, alpha, bg)
            bar.advance(task)
    recs = scoring.image_set_records(scene, method, "novel_view", *nv, lpips_net=lpips_net)
    if al[0]:
        recs += scoring.raw_aligned_records(scene, method, "albedo", *al, lpips_net=lpips_net)[0]
    return recs + scoring.relight_records(scene, method, rl, lpips_net=lpips_net)


def _neus_records(scene: str, label: str, surface: Artifact, ds: Dataset, lpips_net: str | None) -> list[Record]:
    """novel_view of the fitted NeuS radiance field itself (the surface's ``test/<view>.exr``),
    the supplementary's "NeuS" row; nothing when the surface wrote no test renders."""
    nv: Bucket = ([], [], [])
    for v in ds.split("test"):
        path = surface.path / "test" / f"{v.name}.exr"
        if path.is_file():
            _add(nv, exr.read_rgb_exr(path)[..., :3], v.rgb(), v.alpha(), ds.background)
    return scoring.image_set_records(scene, label, "novel_view", *nv, lpips_net=lpips_net) if nv[0] else []


def _time_records(scene: str, method: str, chain: dict[str, Artifact]) -> list[Record]:
    recs = [Record(scene, method, "time", st, float(chain[st].manifest["timings"]["total"]))
            for st in STAGES if st in chain and "total" in chain[st].manifest["timings"]]
    if recs:
        recs.append(Record(scene, method, "time", "total", sum(r.value or 0.0 for r in recs)))
    return recs


def _artifact_records(scene: str, method: str, table: str, art: Artifact | None, keys: tuple[str, ...]) -> list[Record]:
    """Metrics an upstream artifact already measured (geometry, visibility agreement)."""
    if art is None:
        return []
    return [Record(scene, method, table, k, float(art.metrics[k])) for k in keys
            if isinstance(art.metrics.get(k), (int, float))]


def run(ws: Workspace, params: dict) -> Artifact:
    """Evaluate a workspace; ``params['json']`` (optional) gets a copy of the records."""
    params = dict(params)
    force, json_out = bool(params.pop("force", False)), params.pop("json", None)
    p = _params(params)
    if json_out is not None and not Path(json_out).parent.is_dir():
        raise LtraceError(f"--json {json_out}: folder {Path(json_out).parent} does not exist")
    rels = [ws.get(*r.split("/")) for r in p["relight"]] or \
        [a for a in ws.versions("relight") if ws.state(a) == "current"]
    mesh = ws.latest_current("mesh")
    alone = None if rels else ws.latest_current("surface")     # no relight: the NeuS novel views alone
    if not rels and mesh is None and alone is None:
        raise LtraceError(f"nothing to evaluate in {ws.root}: no current relight, mesh or surface artifact")
    datasets = {_chain(ws, a)["dataset"].ref for a in rels}
    if len(datasets) > 1:
        raise LtraceError(f"the relight artifacts come from different datasets ({', '.join(sorted(datasets))})")
    first = rels[0] if rels else (alone or mesh)
    dataset = _chain(ws, first)["dataset"]  # type: ignore[arg-type]
    ds = Dataset(dataset)
    lpips_net = None if p["lpips"] == "none" else p["lpips"]
    lpips_state = "not requested" if lpips_net is None else (load_lpips(lpips_net)[1] or "computed")
    scene = ws.root.resolve().name
    inputs: dict[str, Artifact] = {"dataset": dataset, **{f"relight_{a.version}": a for a in rels}}
    if mesh is not None:
        inputs["mesh"] = mesh
    if alone is not None:
        inputs["surface"] = alone
    with ws.open_run("eval", {**p, "relight": [a.ref for a in rels]}, inputs=inputs, force=force) as run:
        if run.cached is None:
            records: list[Record] = []
            methods: dict[str, str] = {}
            for a in rels:
                chain = _chain(ws, a)
                label = _label(chain)
                label = label if label not in methods else f"{label} ({a.version})"
                methods[label] = a.ref
                with run.timer("images"):
                    records += _method_records(scene, label, a, ds, lpips_net)
                vs_gt = a.metrics.get("visibility_vs_reference")
                if vs_gt:
                    records += [Record(scene, label, "visibility", k, float(vs_gt[k]), "vs exact rays on the GT mesh",
                                       int(vs_gt["pairs"])) for k in VISIBILITY_KEYS]
                else:
                    records += _artifact_records(scene, label, "visibility", chain.get("visibility"), VISIBILITY_KEYS)
                records += _time_records(scene, label, chain)
            surfaces = {c["surface"].ref: c["surface"] for c in map(lambda a: _chain(ws, a), rels) if "surface" in c}
            if alone is not None:
                surfaces[alone.ref] = alone
            for surf in surfaces.values():
                label = "NeuS" if len(surfaces) == 1 else f"NeuS ({surf.version})"
                neus = _neus_records(scene, label, surf, ds, lpips_net)
                records += neus + (_time_records(scene, label, _chain(ws, surf)) if neus else [])
            records += _artifact_records(scene, "Ours", "geometry", mesh, GEOMETRY_KEYS)
            out = run.dir
            tables.write_report(out, records, f"ltrace evaluation: {scene}", {"scene": scene, "methods": methods})
            (out / "plots").mkdir()
            made = [f"plots/{name}" for name in plots.report_plots(out / "plots", records)]
            run.metrics.update({"scene": scene, "methods": methods, "records": len(records),
                                "lpips": "computed" if lpips_state == "computed" else f"n/a: {lpips_state}",
                                "tables": tables.table_order(records), "plots": made})
    assert run.artifact is not None
    if json_out is not None:
        with atomic_path(json_out) as tmp:
            shutil.copyfile(run.artifact.file("records.json"), tmp)
    return run.artifact
