"""``ltrace bench geometry``: surface fitting + mesh extraction per scene, scored against ground truth.

For each scene: ingest (not timed: synthesis of a built-in scene is cached), ``fit-surface``,
``extract-mesh``; one record with wall and process-CPU seconds of the two timed stages, the
test-view PSNR and, where the dataset has a ground-truth mesh, Chamfer-L1 (% of the GT bounding
diameter, with its standard error), normal consistency and F-score at 1 % of that diameter
(``ltcli.metrics.mesh``), over the whole meshes and over the surface the training cameras
observe (``observed_*``; the share of the GT surface that is). The stage functions are passed in (only the CLI imports ``stages``).

Scenes: the built-in ``blocks``, ``thin``, ``glossy`` (100 train views at 128 x 128, the
issue's setting) and ``dtu`` (``<data>/multiview/dtu_scan24*``, 13 images with masks, no
ground-truth mesh: time and turntable only; fitted on all 13 images unless ``dtu_holdout`` holds
some out for val and test, which gives a test PSNR; its mesh keeps the largest connected piece of the
faces at least ``dtu_min_views`` training cameras see, unless ``--set extract-mesh.min_views=N``
/ ``extract-mesh.largest_component=false`` say otherwise).

A scene with carved-out cavities (``blocks``' blind holes and well, ``ltcli.synth.scenes.cavity_boxes``)
also gets ``regions``: each cavity kind's part of the whole-mesh Chamfer and NC deficit
(``ltcli.metrics.mesh.region_shares``), printed below the table.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from rich.table import Table

from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.metrics.mesh import region_shares
from ltcli.synth.scenes import cavity_boxes
from ltcli.workspace import Artifact, Workspace

SCENES = ("blocks", "thin", "glossy", "dtu")
TARGET_CHAMFER_PCT = 0.5
TARGET_NC = 0.95

StageRun = Callable[[Workspace, dict], Artifact]


@dataclass
class GeometryBenchConfig:
    """What every scene runs with. ``iters`` None: the preset's; ``fit_params`` / ``mesh_params``
    are further ``fit-surface`` / ``extract-mesh`` stage params (``--set STAGE.KEY=VALUE``, e.g.
    ``overrides`` of the training config); ``budget_s`` is the wall-time target of fit + mesh per
    scene (reported, not enforced)."""

    preset: str = "fast"
    iters: int | None = None
    resolution: int = 256
    largest_component: bool = False
    dtu_downscale: int = 8
    dtu_holdout: int = 0                   # DTU views each for val and test: 0 fits the mesh on all 13 images
    dtu_min_views: int = 2                 # DTU's clean mesh: drop what fewer views see (its flecks go with
                                           # the largest piece)
    budget_s: float = 600.0
    fit_params: dict[str, Any] = field(default_factory=dict)
    mesh_params: dict[str, Any] = field(default_factory=dict)


def scene_source(name: str, data: Path) -> tuple[str, dict]:
    """The ingest source of scene ``name`` and its extra ingest params."""
    if name in ("blocks", "thin", "glossy"):
        return f"builtin:{name}", {}
    if name == "dtu":
        found = sorted(p for p in (data / "multiview").glob("dtu_scan24*") if p.is_dir())
        if not found:
            raise LtraceError(f"bench geometry: no DTU scan24 folder under {data / 'multiview'}")
        return str(found[0]), {}
    raise LtraceError(f"bench geometry: unknown scene '{name}' (choose from {', '.join(SCENES)})")


CAVITY_SLACK = 1e-4        # world units the cavity boxes grow by, so that their walls and floors are inside
CAVITY_LID = 0.005         # ... and upward, so that a fitted lid over the opening is too


def cavity_regions(boxes: dict[str, list[tuple[np.ndarray, np.ndarray]]], normalization: dict
                   ) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Cavity ``boxes`` (``cavity_boxes``, world frame) grown by ``CAVITY_SLACK`` (and
    ``CAVITY_LID`` upward) and mapped into a dataset's normalized frame (``normalization``: its
    ``scale`` and ``center``), where its GT mesh and the fitted mesh are."""
    scale, centre = float(normalization["scale"]), np.asarray(normalization["center"], np.float64)
    grow = np.array([CAVITY_SLACK, CAVITY_SLACK, CAVITY_LID])
    return {kind: [((lo - CAVITY_SLACK - centre) * scale, (hi + grow - centre) * scale) for lo, hi in bs]
            for kind, bs in boxes.items()}


def _timed(fn: Callable[[], Artifact]) -> tuple[Artifact, float, float]:
    w, c = time.perf_counter(), time.process_time()
    art = fn()
    return art, time.perf_counter() - w, time.process_time() - c


def bench_scene(name: str, ws: Workspace, data: Path, cfg: GeometryBenchConfig, ingest: StageRun,
                fit: StageRun, extract: StageRun) -> dict[str, Any]:
    """Run one scene in ``ws`` (fresh fit and mesh) and return its record (see module docstring)."""
    source, extra = scene_source(name, data)
    mesh_extra: dict[str, Any] = {}
    if name == "dtu":
        extra = {"downscale": cfg.dtu_downscale, "holdout": cfg.dtu_holdout}
        mesh_extra = {"min_views": cfg.dtu_min_views, "largest_component": True}
    ds = ingest(ws, {"path": source, **extra})
    load = os.getloadavg()[0]
    surf, fit_wall, fit_cpu = _timed(lambda: fit(ws, {"preset": cfg.preset, "iters": cfg.iters,
                                                      **cfg.fit_params, "force": True}))
    mesh, mesh_wall, mesh_cpu = _timed(lambda: extract(ws, {"resolution": cfg.resolution,
                                                            "largest_component": cfg.largest_component,
                                                            **mesh_extra, **cfg.mesh_params, "force": True}))
    s, m = surf.metrics, mesh.metrics
    cd, se = m.get("chamfer_l1_pct"), m.get("chamfer_l1_se")
    rec: dict[str, Any] = {
        "scene": name, "source": source, "views_train": ds.metrics["views_train"],
        "size": f"{ds.metrics['width']}x{ds.metrics['height']}", "preset": cfg.preset, "iters": s["iters"],
        "fit_params": cfg.fit_params, "mesh_params": cfg.mesh_params, "resolution": mesh.params["resolution"],
        "largest_component": mesh.params["largest_component"], "min_views": mesh.params.get("min_views", 0),
        "fit_wall_s": fit_wall, "fit_cpu_s": fit_cpu,
        "mesh_wall_s": mesh_wall, "mesh_cpu_s": mesh_cpu, "mesh_timings": mesh.manifest["timings"],
        "total_wall_s": fit_wall + mesh_wall, "test_psnr": s["test_psnr"], "test_ssim": s["test_ssim"],
        "chamfer_l1_pct": cd,
        "chamfer_l1_pct_se": None if se is None or m.get("gt_diagonal") is None else 100.0 * se / m["gt_diagonal"],
        "normal_consistency": m.get("normal_consistency"), "fscore": m.get("fscore"),
        "observed_chamfer_l1_pct": m.get("observed_chamfer_l1_pct"),
        "observed_normal_consistency": m.get("observed_normal_consistency"),
        "observed_fscore": m.get("observed_fscore"), "observed_fraction_gt": m.get("observed_fraction_gt"),
        "n_samples": m.get("n_samples"), "faces": m["faces"], "components": m.get("components"),
        "turntable": str(mesh.path / "turntable.png"), "views": str(mesh.path / "views.png"),
        "surface": surf.ref, "mesh": mesh.ref,
        "load_avg_start": load, "cpu_count": os.cpu_count(),
    }
    boxes = cavity_boxes(name)
    data = Dataset(ds) if boxes else None
    if data is not None and data.gt_mesh_path is not None:
        pred = trimesh.load(mesh.path / f"mesh.{mesh.params['format']}", force="mesh")
        rec["regions"] = region_shares(pred, trimesh.load(data.gt_mesh_path, force="mesh"),
                                       cavity_regions(boxes, data.normalization))
    rec["within_budget"] = rec["total_wall_s"] <= cfg.budget_s
    rec["targets_met"] = (None if cd is None else
                          bool(cd <= TARGET_CHAMFER_PCT and m["normal_consistency"] >= TARGET_NC))
    ocd = rec["observed_chamfer_l1_pct"]
    rec["observed_targets_met"] = (None if ocd is None else bool(ocd <= TARGET_CHAMFER_PCT and
                                                                 rec["observed_normal_consistency"] >= TARGET_NC))
    return rec


def _f(v: Any, fmt: str) -> str:
    return "n/a" if v is None else format(v, fmt)


def results_table(records: list[dict[str, Any]], cfg: GeometryBenchConfig) -> Table:
    """One row per scene record."""
    t = Table(title=f"ltrace bench geometry: preset {cfg.preset}, marching cubes {cfg.resolution}^3 "
                    f"(targets: Chamfer <= {TARGET_CHAMFER_PCT} %, NC >= {TARGET_NC}, <= {cfg.budget_s / 60:.0f} min)")
    for col in ("scene", "views", "steps", "fit wall s", "fit CPU s", "mesh wall s", "mesh CPU s",
                "test PSNR dB", "Chamfer %diam", "NC", "F@1%", "observed: Chamfer %", "NC", "F@1%",
                "share of GT", "load"):
        t.add_column(col, justify="right")
    for r in records:
        cd = "n/a" if r["chamfer_l1_pct"] is None else f"{r['chamfer_l1_pct']:.3f}±{r['chamfer_l1_pct_se']:.3f}"
        t.add_row(r["scene"], f"{r['views_train']} @ {r['size']}", str(r["iters"]), f"{r['fit_wall_s']:.0f}",
                  f"{r['fit_cpu_s']:.0f}", f"{r['mesh_wall_s']:.0f}", f"{r['mesh_cpu_s']:.0f}",
                  _f(r["test_psnr"], ".2f"), cd, _f(r["normal_consistency"], ".4f"), _f(r["fscore"], ".4f"),
                  _f(r.get("observed_chamfer_l1_pct"), ".3f"), _f(r.get("observed_normal_consistency"), ".4f"),
                  _f(r.get("observed_fscore"), ".4f"), _f(r.get("observed_fraction_gt"), ".2f"),
                  f"{r['load_avg_start']:.1f}")
    return t
