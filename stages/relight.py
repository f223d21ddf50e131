"""``ltrace relight``: factors (+ the visibility, dataset and surface it was made from) + HDR
probes -> a ``relight`` artifact.

Geometry, as the factors were trained: the factors' visibility artifact says which surface its
points and shadows came from (``sdf``: the ground-truth mesh baked to a grid, the fitted NeuS
surface, or a mesh artifact's SDF grid) and by which ``method`` (ltrace / volume / mesh) with
which L-Tracing knobs; relighting uses the same, unless ``--method`` / ``--iters`` override
them. A view that the visibility artifact already holds at the render size is reused as it is
(its points, normals and visibility: ``ltcli.relight.stored``), so no ray is traced again;
other views are traced (``ltcli.relight.views``). The factors (albedo, specular BRDF) are
evaluated at the hits and shaded under the learned light, every probe and every OLAT texel at
once (``ltcli.relight.render``: the BRDF is evaluated once per view for all lights).

Probes: resolved (``ltcli.relight.probe.resolve_probe``), rotated, resampled by area to the light
grid (``--lights HxW``, default the factors' grid), scaled by the exposure rule
(``ltcli.relight.exposure``; default ``none``). Probes and OLAT texels are checked before
anything is written, so bad input leaves no artifact.

Payload: ``novel/<view>.exr`` (under the learned light), ``albedo/<view>.exr``,
``relit/<probe>/<view>.exr``, ``olat/<texel>/<view>.exr``, ``visibility/<view>.exr`` (Y: mean V
over the front-lit texels), ``lights/<probe>.exr`` (the light as shaded, exposure applied,
h x w lat-long) -- each EXR linear float32 with an sRGB PNG preview beside it -- and
``contact_sheet.png`` (views x [learned light, probes], light swatches on top).
With ``visibility_vs_gt`` (default) and a ground-truth mesh in the dataset, the shadow rays are
also cast exactly against that mesh (Embree, toward the same hits from outside, with a 0.02
tolerance at the hit: ``views.mesh_reference_visibility``) and the agreement goes into the
metrics (``visibility_vs_reference``), which ``ltrace evaluate`` tables per method.
``--res PX`` renders at the dataset size divided by the integer n nearest to (longest side / PX),
so the ground truth block-averages exactly onto the renders.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.factorize.checkpoint import load_factors
from ltcli.io import probes
from ltcli.lights import LightGrid
from ltcli.relight.exposure import RULES, exposure_scales
from ltcli.relight.job import RelightJob, run_job
from ltcli.relight.probe import PreparedProbe, olat_light, parse_texels, prepare_probe, resolve_probe
from ltcli.relight.stored import stored_view
from ltcli.relight.views import (HitsFn, VisibilityFn, factorizer_material, ltrace_visibility, mesh_hits,
                                 mesh_reference_visibility, mesh_visibility_fn, sdf_hits, volume_visibility_fn)
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import GT_GRID_BOUND, mesh_to_grid
from ltcli.sdf.neural import load_surface_sdf
from ltcli.tracing.mesh import MeshCaster
from ltcli.tracing.params import LTraceParams
from ltcli.tracing.volume import VolumeParams
from ltcli.workspace import Artifact, Workspace, sha256_file

DEFAULTS: dict[str, Any] = {"probes": [], "rotate": 0.0, "exposure": "none", "views": "test", "olat": [],
                            "olat_intensity": 200.0, "res": None, "lights": None, "method": None,
                            "iters": None, "filter": "sphere", "visibility_vs_gt": True}
METHODS = ("ltrace", "mesh", "volume")
LT_KEYS = ("iters", "rule", "eps", "offset", "start", "relax", "adaptive", "lipschitz", "radius", "delta")


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"relight: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    if not p["probes"] and not p["olat"]:
        raise LtraceError("relight: give at least one --probe (or --olat texels)")
    if p["exposure"] not in RULES:
        raise LtraceError(f"--exposure must be one of {', '.join(RULES)}; got {p['exposure']!r}")
    if p["method"] is not None and p["method"] not in METHODS:
        raise LtraceError(f"--method must be one of {', '.join(METHODS)}; got {p['method']!r}")
    if p["views"] not in ("train", "val", "test"):
        raise LtraceError(f"--views must be train, val or test; got {p['views']!r}")
    if p["res"] is not None and int(p["res"]) < 8:
        raise LtraceError(f"--res must be at least 8 pixels, got {p['res']}")
    if p["iters"] is not None and int(p["iters"]) < 1:
        raise LtraceError(f"--iters must be positive, got {p['iters']}")
    if not float(p["olat_intensity"]) > 0:
        raise LtraceError(f"--olat-intensity must be positive, got {p['olat_intensity']}")
    if p["filter"] not in probes.FILTERS:
        raise LtraceError(f"--filter must be one of {', '.join(probes.FILTERS)}")
    p["probes"] = [str(resolve_probe(x).resolve()) for x in p["probes"]]
    if len({Path(x).stem for x in p["probes"]}) != len(p["probes"]):
        raise LtraceError("relight: two probes share a file name; outputs are filed by name")
    p["rotate"], p["olat_intensity"] = float(p["rotate"]), float(p["olat_intensity"])
    if not isinstance(p["olat"], str):
        p["olat"] = [int(k) for k in p["olat"]]
    return p


def _input(ws: Workspace, art: Artifact, stage: str) -> Artifact | None:
    ref = next((r["ref"] for r in art.inputs.values() if r["ref"].startswith(f"{stage}/")), None)
    return None if ref is None else ws.get(*ref.split("/"))


def _geometry(ws: Workspace, vis: Artifact, ds: Dataset, method: str, lt: LTraceParams
              ) -> tuple[HitsFn, VisibilityFn, str]:
    """Camera hits and shadow rays on the surface the visibility artifact traced (see module docstring)."""
    sdf_kind = vis.params["sdf"]
    if sdf_kind == "gt-mesh":
        if ds.gt_mesh_path is None:
            raise LtraceError(f"{vis.ref} traced the ground-truth mesh, which {ds.artifact.ref} no longer has")
        mesh = trimesh.load(ds.gt_mesh_path, force="mesh")
        what = "gt-mesh"
    else:
        src = _input(ws, vis, "surface" if sdf_kind == "surface" else "mesh")
        if src is None:
            raise LtraceError(f"{vis.ref} (--sdf {sdf_kind}) records no {sdf_kind} input")
        what = src.ref
        mesh = None
        if sdf_kind == "grid" or method == "mesh":
            mesh_art = src if sdf_kind == "grid" else _input(ws, vis, "mesh")
            if mesh_art is None:
                raise LtraceError(f"--method mesh needs the mesh artifact {vis.ref} was traced with")
            if method == "mesh":
                mesh = trimesh.load(mesh_art.file(f"mesh.{mesh_art.params['format']}"), force="mesh")
    if method == "mesh":
        assert mesh is not None
        caster = MeshCaster(mesh)
        return mesh_hits(caster), mesh_visibility_fn(mesh), f"mesh:{what}"
    if sdf_kind == "gt-mesh":
        sdf = mesh_to_grid(mesh, res=int(vis.params["grid_res"]), bound=GT_GRID_BOUND)
    elif sdf_kind == "surface":
        sdf = load_surface_sdf(_input(ws, vis, "surface").path)  # type: ignore[union-attr]
    else:
        mesh_art = _input(ws, vis, "mesh")
        meta = json.loads(mesh_art.file("sdf_grid.json").read_text())  # type: ignore[union-attr]
        sdf = GridSDF(np.load(mesh_art.file("sdf_grid.npy")), bound=float(meta["bound"]),  # type: ignore[union-attr]
                      lipschitz=float(meta.get("lipschitz", 1.0)))
    if method == "volume":
        return sdf_hits(sdf), volume_visibility_fn(sdf, VolumeParams()), f"volume:{what}"
    return sdf_hits(sdf), ltrace_visibility(sdf, lt), f"ltrace@{lt.iters}:{what}"


def run(ws: Workspace, params: dict) -> Artifact:
    """Relight the newest current factors (or ``params['from']``); ``force`` reruns."""
    params = dict(params)
    force, spec = bool(params.pop("force", False)), params.pop("from", None)
    p = _params(params)
    factors = ws.resolve_input("factors", spec)
    dataset, vis = _input(ws, factors, "dataset"), _input(ws, factors, "visibility")
    if dataset is None or vis is None:
        raise LtraceError(f"{factors.ref} does not record its dataset and visibility inputs")
    ds = Dataset(dataset)
    views = ds.split(p["views"])
    if not views:
        raise LtraceError(f"{dataset.ref} has no {p['views']} views")
    model = load_factors(factors.path)
    train_grid: LightGrid = model.grid
    grid = LightGrid.parse(p["lights"]) if p["lights"] else train_grid
    same_grid = (grid.h, grid.w) == (train_grid.h, train_grid.w)
    with torch.no_grad():
        learned = model.light().detach().cpu().numpy().astype(np.float32)
    learned_on_grid = learned if same_grid else \
        probes.resample_probe(learned.reshape(train_grid.h, train_grid.w, 3), grid.h, grid.w).reshape(-1, 3)
    prepared: list[PreparedProbe] = [prepare_probe(x, grid, p["rotate"], filter=p["filter"]) for x in p["probes"]]
    scales = exposure_scales(p["exposure"], [q.light for q in prepared], grid, learned_on_grid) if prepared else []
    p["olat"] = parse_texels(p["olat"], grid) if isinstance(p["olat"], str) else p["olat"]
    for k in p["olat"]:
        olat_light(grid, k)                              # range check before anything is written
    method = p["method"] or vis.params["method"]
    lt = LTraceParams(**{**{k: vis.params[k] for k in LT_KEYS if k in vis.params},
                         **({"iters": int(p["iters"])} if p["iters"] else {})})
    hits, vis_fn, vis_what = _geometry(ws, vis, ds, method, lt)
    reuse = method == vis.params["method"] and (p["iters"] is None or p["iters"] == vis.params.get("iters"))
    gt_mesh = ds.gt_mesh_path if p["visibility_vs_gt"] else None
    reference = mesh_reference_visibility(trimesh.load(gt_mesh, force="mesh")) if gt_mesh is not None else None
    sources = {"probes": {q.path.as_posix(): sha256_file(q.path) for q in prepared}}
    with ws.open_run("relight", p, inputs={"factors": factors, "visibility": vis, "dataset": dataset},
                     sources=sources, force=force) as run:
        if run.cached is not None:
            return run.cached
        job = RelightJob(views=[(v.name, v.camera) for v in views], hits=hits, visibility=vis_fn,
                         material=factorizer_material(model), learned=learned, train_grid=train_grid, grid=grid,
                         probes=prepared, scales=scales, olat=p["olat"], olat_intensity=p["olat_intensity"],
                         res=p["res"], background=ds.background, reference=reference,
                         stored=(lambda name, cam, g: stored_view(vis.path / "views" / name, cam, g)) if reuse else None)
        run.metrics.update(run_job(job, run.dir, run.timer))
        run.metrics["visibility_sdf"] = vis_what
    assert run.artifact is not None
    return run.artifact
