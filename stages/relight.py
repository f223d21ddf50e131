"""``ltrace relight``: factors (+ its surface and dataset) + HDR probes -> a ``relight`` artifact.

Work, per view of the requested split: sphere-trace the camera rays into the fitted surface
(``ltcli.relight.views.view_hits``), trace shadow rays from the hits to every texel of the light
grid (``--method ltrace``: L-Tracing, on the SDF grid of a current mesh artifact of the same
surface when there is one, the fast Numba path, else on the neural SDF; ``mesh``: Embree on that
mesh artifact's mesh; ``volume``: NeuS volume integration on the neural SDF), evaluate the factors (albedo, specular BRDF)
at the hits and shade under the learned light, every probe and every OLAT texel at once
(``ltcli.relight.render``: the BRDF is evaluated once per view for all lights).

Probes: resolved (``ltcli.relight.probe.resolve_probe``), rotated, resampled by area to the light
grid (``--lights HxW``, default the factors' grid), scaled by the exposure rule
(``ltcli.relight.exposure``; default ``none``). All probes are read and checked before anything is
written, so a bad probe leaves no artifact.

Payload:
``novel/<view>.exr`` (under the learned light), ``albedo/<view>.exr``,
``relit/<probe>/<view>.exr``, ``olat/<texel>/<view>.exr``, ``visibility/<view>.exr`` (Y: mean V
over the front-lit texels), ``lights/<probe>.exr`` (the light as shaded, exposure applied,
h x w lat-long) -- each EXR linear float32 with an sRGB PNG preview beside it -- and
``contact_sheet.png`` (views x [learned light, probes], light swatches on top).
With ``visibility_vs_gt`` (default) and a ground-truth mesh in the dataset, the shadow rays are
also cast exactly against that mesh (Embree, from the same fitted-surface hits) and the
agreement goes into the metrics (``visibility_vs_reference``: agreement, false shadow, false
light over the front-lit pairs), which ``ltrace evaluate`` tables per method.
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
from ltcli.io import probes
from ltcli.lights import LightGrid
from ltcli.relight.exposure import RULES, exposure_scales
from ltcli.relight.job import RelightJob, run_job
from ltcli.relight.probe import PreparedProbe, olat_light, parse_texels, prepare_probe, resolve_probe
from ltcli.relight.views import (VisibilityFn, factorizer_material, ltrace_visibility, mesh_visibility_fn,
                                 volume_visibility_fn)
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.neural import load_surface_sdf
from ltcli.tracing.params import LTraceParams
from ltcli.tracing.volume import VolumeParams
from ltcli.workspace import Artifact, Workspace, sha256_file

DEFAULTS: dict[str, Any] = {"probes": [], "rotate": 0.0, "exposure": "none", "views": "test", "olat": [],
                            "olat_intensity": 200.0, "res": None, "lights": None, "method": "ltrace",
                            "iters": 20, "filter": "sphere", "visibility_vs_gt": True}
METHODS = ("ltrace", "mesh", "volume")


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"relight: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    if not p["probes"] and not p["olat"]:
        raise LtraceError("relight: give at least one --probe (or --olat texels)")
    if p["exposure"] not in RULES:
        raise LtraceError(f"--exposure must be one of {', '.join(RULES)}; got {p['exposure']!r}")
    if p["method"] not in METHODS:
        raise LtraceError(f"--method must be one of {', '.join(METHODS)}; got {p['method']!r}")
    if p["views"] not in ("train", "val", "test"):
        raise LtraceError(f"--views must be train, val or test; got {p['views']!r}")
    if p["res"] is not None and int(p["res"]) < 8:
        raise LtraceError(f"--res must be at least 8 pixels, got {p['res']}")
    if int(p["iters"]) < 1:
        raise LtraceError(f"--iters must be positive, got {p['iters']}")
    if not float(p["olat_intensity"]) > 0:
        raise LtraceError(f"--olat-intensity must be positive, got {p['olat_intensity']}")
    if p["filter"] not in probes.FILTERS:
        raise LtraceError(f"--filter must be one of {', '.join(probes.FILTERS)}")
    p["probes"] = [str(resolve_probe(x).resolve()) for x in p["probes"]]
    if len({Path(x).stem for x in p["probes"]}) != len(p["probes"]):
        raise LtraceError("relight: two probes share a file name; outputs are filed by name")
    p["rotate"], p["olat_intensity"], p["iters"] = float(p["rotate"]), float(p["olat_intensity"]), int(p["iters"])
    if not isinstance(p["olat"], str):
        p["olat"] = [int(k) for k in p["olat"]]
    return p


def _upstream(ws: Workspace, art: Artifact, stage: str) -> Artifact | None:
    """The first artifact of ``stage`` among ``art``'s inputs, breadth first."""
    queue, seen = [art], set()
    while queue:
        a = queue.pop(0)
        for ref in a.inputs.values():
            if ref["ref"] in seen:
                continue
            seen.add(ref["ref"])
            st, ver = ref["ref"].split("/")
            up = ws.get(st, ver)
            if st == stage:
                return up
            queue.append(up)
    return None


def _load_factors(factors: Artifact) -> torch.nn.Module:
    """The trained ``Factorizer`` of a factors artifact (the factorize stage's reader)."""
    try:
        from ltcli.factorize.checkpoint import load_factors
    except ImportError:
        raise LtraceError(f"{factors.ref}: this ltrace has no factors reader (ltcli.factorize.checkpoint."
                          "load_factors) yet") from None
    return load_factors(factors.path)


def _load_surface(surface: Artifact) -> SDF:
    return load_surface_sdf(surface.path)


def _current_mesh(ws: Workspace, surface: Artifact) -> Artifact | None:
    """The newest current mesh artifact made from ``surface``."""
    for mesh in reversed(ws.versions("mesh")):
        if mesh.inputs.get("surface", {}).get("ref") == surface.ref and ws.state(mesh) == "current":
            return mesh
    return None


def _visibility(ws: Workspace, surface: Artifact, hits_sdf: SDF, method: str, iters: int) -> tuple[VisibilityFn, str]:
    """The shadow-ray method and what it traces: L-Tracing on the mesh artifact's SDF grid when
    there is one (else the neural SDF), Embree on the extracted mesh, or volume integration."""
    mesh = _current_mesh(ws, surface)
    if method == "volume":
        return volume_visibility_fn(hits_sdf, VolumeParams()), "volume:neural"
    if method == "mesh":
        if mesh is None:
            raise LtraceError(f"--method mesh needs a current mesh artifact of {surface.ref} (run 'ltrace extract-mesh')")
        rel = f"mesh.{mesh.params['format']}"
        return mesh_visibility_fn(trimesh.load(mesh.file(rel), force="mesh")), f"mesh:{mesh.ref}"
    if mesh is not None and (mesh.path / "sdf_grid.npy").is_file():
        meta = json.loads(mesh.file("sdf_grid.json").read_text())
        grid = GridSDF(np.ascontiguousarray(np.load(mesh.file("sdf_grid.npy"))), bound=float(meta["bound"]),
                       lipschitz=float(meta.get("lipschitz", 1.0)))
        return ltrace_visibility(grid, LTraceParams(iters=iters)), f"ltrace:grid:{mesh.ref}"
    return ltrace_visibility(hits_sdf, LTraceParams(iters=iters)), "ltrace:neural"


def run(ws: Workspace, params: dict) -> Artifact:
    """Relight the newest current factors (or ``params['from']``); ``force`` reruns."""
    params = dict(params)
    force, spec = bool(params.pop("force", False)), params.pop("from", None)
    p = _params(params)
    factors = ws.resolve_input("factors", spec)
    dataset = _upstream(ws, factors, "dataset")
    surface = _upstream(ws, factors, "surface")
    if dataset is None or surface is None:
        raise LtraceError(f"{factors.ref} does not lead back to a dataset and a surface artifact")
    ds = Dataset(dataset)
    views = ds.split(p["views"])
    if not views:
        raise LtraceError(f"{dataset.ref} has no {p['views']} views")
    model = _load_factors(factors)
    train_grid: LightGrid = model.grid
    grid = LightGrid.parse(p["lights"]) if p["lights"] else train_grid
    with torch.no_grad():
        learned = model.light().detach().cpu().numpy().astype(np.float32)
    learned_on_grid = learned if (grid.h, grid.w) == (train_grid.h, train_grid.w) else \
        probes.resample_probe(learned.reshape(train_grid.h, train_grid.w, 3), grid.h, grid.w).reshape(-1, 3)
    prepared: list[PreparedProbe] = [prepare_probe(x, grid, p["rotate"], filter=p["filter"]) for x in p["probes"]]
    scales = exposure_scales(p["exposure"], [q.light for q in prepared], grid, learned_on_grid) if prepared else []
    p["olat"] = parse_texels(p["olat"], grid) if isinstance(p["olat"], str) else p["olat"]
    for k in p["olat"]:
        olat_light(grid, k)                              # range check before anything is written
    hits_sdf = _load_surface(surface)
    vis_fn, vis_what = _visibility(ws, surface, hits_sdf, p["method"], p["iters"])
    gt_mesh = ds.gt_mesh_path if p["visibility_vs_gt"] else None
    reference = mesh_visibility_fn(trimesh.load(gt_mesh, force="mesh")) if gt_mesh is not None else None
    sources = {"probes": {q.path.as_posix(): sha256_file(q.path) for q in prepared}}
    inputs = {"factors": factors, "surface": surface, "dataset": dataset}
    with ws.open_run("relight", p, inputs=inputs, sources=sources, force=force) as run:
        if run.cached is not None:
            return run.cached
        job = RelightJob(views=[(v.name, v.camera) for v in views], hits_sdf=hits_sdf,
                         visibility=vis_fn,
                         material=factorizer_material(model), learned=learned, train_grid=train_grid, grid=grid,
                         probes=prepared, scales=scales, olat=p["olat"], olat_intensity=p["olat_intensity"],
                         res=p["res"], background=ds.background, reference=reference)
        run.metrics.update(run_job(job, run.dir, run.timer))
        run.metrics["visibility_sdf"] = vis_what
    assert run.artifact is not None
    return run.artifact
