"""Stage ``extract-mesh``: surface artifact -> mesh artifact.

Payload: ``mesh.<fmt>`` (normalized frame; vertex normals, optional vertex colors),
``mesh_original.<fmt>`` with ``original_units`` (the dataset's original frame and units),
``sdf_grid.npy`` (R^3 float32, [z, y, x], over [-1, 1]^3: ``ltcli.sdf.GridSDF(values, bound=1)``)
with ``sdf_grid.json``, ``turntable.png``, and ``views.png``: the mesh from up to ``VIEW_ROWS``
training cameras spread over the split (grey, in its vertex colors) beside their photos, at most
``VIEW_SIDE`` px on a side. Metrics against the dataset's ground-truth mesh
(``ltcli.metrics.mesh``) when it has one: over the whole meshes and, as ``observed_*``, over
the surface the training cameras see (``observed_fraction_pred`` / ``_gt``: how much that is).
Unless ``bilateral_passes`` is 0, the marching-cubes mesh is denoised by the crease-preserving
bilateral normal filter (``ltcli.mesh_filter``); ``smooth`` > 0 low-passes the SDF samples
before marching cubes (the default until session 39). With ``min_views`` N >= 1 the mesh then
keeps only the faces at least N training cameras see (an open mesh of what the images
constrain; the metrics then score that mesh); ``largest_component`` then keeps the biggest
connected piece of that (the crop leaves flecks). The turntable orbits the training cameras'
up axis (``ltcli.cameras.cameras_up``: +Z for the built-in scenes and lego, about -Z in DTU's
frame).
"""

from __future__ import annotations

import json

import numpy as np
import trimesh

from ltcli.cameras import cameras_up
from ltcli.dataset import Dataset
from ltcli.datasets.common import evenly_spaced
from ltcli.datasets.load import shrink_to
from ltcli.errors import LtraceError
from ltcli.io.images import write_png
from ltcli.mesh_filter import BilateralFilter, bilateral_filter
from ltcli.meshing import (camera_views, extract_mesh, largest_component, sample_grid, save_mesh_file, turntable,
                           vertex_colors)
from ltcli.metrics.mesh import mesh_metrics
from ltcli.metrics.observed import crop_to_observed
from ltcli.sdf.neural import load_surface_sdf
from ltcli.workspace import Artifact, Workspace

#: The bilateral mesh filter by default (15 normal passes, sigma 0.3), not the Gaussian SDF filter (smooth
#: 0.006 until session 39): NC +0.0011 to +0.0031 and a lower Chamfer on six bench fits (docs/geometry.md)
DEFAULTS = {"resolution": 256, "grid_resolution": 128, "largest_component": False, "smooth": 0.0,
            "bilateral_passes": BilateralFilter.normal_passes, "bilateral_sigma": BilateralFilter.normal_sigma,
            "min_views": 0,
            "format": "ply", "colors": True, "original_units": False}
GRID_BOUND = 1.0
VIEW_ROWS = 4           # training views in views.png
VIEW_SIDE = 256         # ... each block-averaged to at most this many pixels on its longer side


def _bilateral(p: dict) -> BilateralFilter:
    """The mesh filter's parameters from the stage's (validated: a one-line error when bad)."""
    try:
        return BilateralFilter(normal_passes=p["bilateral_passes"], normal_sigma=p["bilateral_sigma"])
    except LtraceError as exc:
        raise LtraceError(f"extract-mesh --bilateral / --bilateral-sigma: {exc}") from None


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"extract-mesh: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **params}
    if p["format"] not in ("ply", "obj", "glb"):
        raise LtraceError(f"--format must be ply, obj or glb, got '{p['format']}'")
    if isinstance(p["smooth"], bool) or not isinstance(p["smooth"], (int, float)) or not p["smooth"] >= 0:
        raise LtraceError(f"--smooth must be >= 0, got {p['smooth']}")
    _bilateral(p)
    if isinstance(p["min_views"], bool) or not (isinstance(p["min_views"], int) and p["min_views"] >= 0):
        raise LtraceError(f"--min-views must be an integer >= 0, got {p['min_views']!r}")
    if int(p["resolution"]) < 16 or int(p["grid_resolution"]) < 2:
        raise LtraceError("--resolution must be >= 16 and --grid-resolution >= 2")
    return p


def run(ws: Workspace, params: dict) -> Artifact:
    """Mesh the newest current surface (or ``params['from']``); ``force`` reruns."""
    params = dict(params)
    force, spec = bool(params.pop("force", False)), params.pop("from", None)
    p = _params(params)
    surface = ws.resolve_input("surface", spec)
    ds_ref = surface.inputs.get("dataset", {}).get("ref")
    if ds_ref is None:
        raise LtraceError(f"{surface.ref} records no dataset input")
    stage, version = ds_ref.split("/")
    dataset = ws.get(stage, version)
    ds = Dataset(dataset)
    train = ds.split("train")
    train_cams = [v.camera for v in train]
    sdf = load_surface_sdf(surface.path)
    cfg = json.loads(surface.file("config.json").read_text())
    lo, hi = (np.array(c, np.float64) for c in cfg["field"]["aabb"]) if cfg["field"]["kind"] == "grid" else \
        (np.full(3, -1.0), np.full(3, 1.0))
    with ws.open_run("mesh", p, inputs={"surface": surface, "dataset": dataset}, force=force) as run:
        if run.cached is not None:
            return run.cached
        out = run.dir
        with run.timer("marching_cubes"):
            mesh = extract_mesh(sdf, int(p["resolution"]), lo, hi, smooth=float(p["smooth"]))
        if p["bilateral_passes"] > 0:
            with run.timer("bilateral_filter"):
                mesh = bilateral_filter(mesh, _bilateral(p))
        if int(p["min_views"]) > 0:
            with run.timer("observed_crop"):
                try:
                    mesh = crop_to_observed(mesh, train_cams, min_views=int(p["min_views"]))
                except ValueError as exc:
                    raise LtraceError(f"extract-mesh --min-views: {exc}") from None
        if p["largest_component"]:                  # after the crop, which leaves flecks
            mesh = largest_component(mesh)
        if p["colors"]:
            with run.timer("colors"):
                mesh.visual.vertex_colors = vertex_colors(mesh, sdf.radiance)
        save_mesh_file(out / f"mesh.{p['format']}", mesh)
        if p["original_units"]:
            orig = mesh.copy()
            orig.apply_transform(np.asarray(ds.normalization["to_original"], np.float64))
            save_mesh_file(out / f"mesh_original.{p['format']}", orig)
        with run.timer("sdf_grid"):
            r = int(p["grid_resolution"])
            grid = np.lib.format.open_memmap(out / "sdf_grid.npy", mode="w+", dtype=np.float32, shape=(r, r, r))
            sample_grid(sdf, r, np.full(3, -GRID_BOUND), np.full(3, GRID_BOUND), grid)
            grid.flush()
            del grid
        (out / "sdf_grid.json").write_text(json.dumps({"resolution": r, "bound": GRID_BOUND, "order": "zyx",
                                                       "lipschitz": sdf.lipschitz}))
        with run.timer("turntable"):
            write_png(out / "turntable.png", turntable(mesh, up=cameras_up(train_cams)), srgb_encode=False)
        with run.timer("views"):
            picks = [train[i] for i in evenly_spaced(len(train), VIEW_ROWS)]
            shrunk = [shrink_to(v.rgb(), v.camera, VIEW_SIDE) for v in picks]
            write_png(out / "views.png", camera_views(mesh, [c for _, c in shrunk], [im for im, _ in shrunk]),
                      srgb_encode=False)
        run.metrics.update({"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
                            "watertight": bool(mesh.is_watertight),
                            "components": int(len(mesh.split(only_watertight=False))),
                            "chamfer_l1": None, "chamfer_l1_pct": None, "normal_consistency": None, "fscore": None})
        if ds.gt_mesh_path is not None:
            with run.timer("metrics"):
                gt = trimesh.load(ds.gt_mesh_path, force="mesh")
                pred = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
                m = mesh_metrics(pred, gt)
                seen = mesh_metrics(pred, gt, cameras=train_cams)
            run.metrics.update(m.to_dict())
            run.metrics.update({k if k.startswith("observed_") else f"observed_{k}": v
                                for k, v in seen.to_dict().items() if k not in ("gt_diagonal", "threshold", "n_samples")})
    assert run.artifact is not None
    return run.artifact
