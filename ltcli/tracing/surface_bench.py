"""``ltrace bench surface-visibility``: L-Tracing on a fitted surface against its SDF grid.

``ltrace visibility`` traces the fitted NeuS SDF itself (``--sdf surface``: the field, through
the torch tracer) or the grid ``extract-mesh`` sampled from it (``--sdf grid``: ``sdf_grid.npy``,
through the Numba kernel). This bench traces both from the same surface points toward the same
light texels with the same L-Tracing parameters, and reports each one's time and how often they
agree with each other and with exact rays (Embree): on the extracted mesh (the fitted surface's
own occluders) and, when the dataset has one, on the ground-truth mesh. The references take a
ray from outside toward the point (``mesh_reference_visibility``), since the points lie on the
grid's zero level, near both meshes but not on them.

Points: the first hits of the camera rays of ``views`` training views (evenly spread over the
split) at 1/``downscale`` of their size, sphere-traced on the grid. Agreement is over the
front-lit (point, texel) pairs: the shadow rays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh

from ltcli.dataset import Dataset
from ltcli.datasets.common import evenly_spaced
from ltcli.errors import LtraceError
from ltcli.lights import LightGrid
from ltcli.rays import camera_rays
from ltcli.relight.views import mesh_reference_visibility
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.neural import load_surface_sdf
from ltcli.tracing.camera import trace_surface
from ltcli.tracing.ltrace import choose_backend, trace_visibility
from ltcli.tracing.pairs import front_facing_cos
from ltcli.tracing.params import LTraceParams
from ltcli.workspace import Workspace


@dataclass
class SurfaceBenchConfig:
    """Which points and lights: ``views`` training views at 1/``downscale``, a ``lights`` (H, W)
    lat-long grid, L-Tracing at ``iters`` steps (the other knobs at their defaults)."""

    views: int = 2
    downscale: int = 2
    lights: tuple[int, int] = (16, 32)
    iters: int = 20


def surface_points(grid: GridSDF, ds: Dataset, cfg: SurfaceBenchConfig) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) and unit normals (P, 3), float32, normalized frame: the grid's first hits of
    the camera rays of ``cfg.views`` evenly spread training views at 1/``cfg.downscale``."""
    train = ds.split("train")
    if not train:
        raise LtraceError(f"{ds.artifact.ref} has no train views")
    pts, nrm = [], []
    for i in evenly_spaced(len(train), cfg.views):
        cam = train[i].camera.scaled(1.0 / cfg.downscale) if cfg.downscale > 1 else train[i].camera
        hit, _, p, n = trace_surface(grid, *camera_rays(cam))
        pts.append(p[hit])
        nrm.append(n[hit])
    points = np.concatenate(pts)
    if len(points) == 0:
        raise LtraceError("no camera ray of the chosen views hits the surface")
    return points, np.concatenate(nrm)


def _agreement(a: np.ndarray, b: np.ndarray, front: np.ndarray) -> float:
    """Share of the front-lit pairs (``front`` (P, L) bool) where binary visibilities a, b agree."""
    return float(((a >= 0.5) == (b >= 0.5))[front].mean())


def compare_tracers(sdfs: dict[str, SDF], points: np.ndarray, normals: np.ndarray, dirs: np.ndarray,
                    references: dict[str, np.ndarray], params: LTraceParams) -> dict[str, dict]:
    """L-Tracing of every SDF in ``sdfs`` from the same points (P, 3) with unit normals (P, 3)
    toward the unit directions (L, 3) (normalized frame), timed; per SDF: ``tracer`` (numba or
    torch), ``seconds``, ``rays``, ``rays_per_s``, ``mean_steps``, ``agree`` (with each of the
    ``references``: (P, L) visibilities, e.g. exact rays on a mesh) and ``agree_with`` (with each
    other SDF's result), over the front-lit pairs."""
    front = front_facing_cos(normals, dirs) > 0
    for sdf in sdfs.values():                          # compile / load the Numba cache outside the timing
        if choose_backend(sdf, "auto") == "numba":
            trace_visibility(sdf, points[:8], normals[:8], dirs, params)
    results, out = {}, {}
    for name, sdf in sdfs.items():
        t0 = time.perf_counter()
        results[name] = trace_visibility(sdf, points, normals, dirs, params)
        out[name] = {"tracer": choose_backend(sdf, "auto"), "seconds": time.perf_counter() - t0}
    for name, r in results.items():
        out[name] |= {"rays": r.rays, "rays_per_s": r.rays / max(out[name]["seconds"], 1e-9),
                      "mean_steps": float(r.steps[front].mean()),
                      "agree": {k: _agreement(r.vis, ref, front) for k, ref in references.items()},
                      "agree_with": {k: _agreement(r.vis, o.vis, front) for k, o in results.items() if k != name}}
    return out


def bench_workspace(ws: Workspace, cfg: SurfaceBenchConfig) -> list[dict]:
    """One record per SDF (``sdf``: surface, grid) of the workspace's current surface and mesh
    artifacts, :func:`compare_tracers`' fields with the references ``mesh`` (exact rays on the
    extracted mesh) and, when the dataset has one, ``gt`` (on the ground-truth mesh), plus the
    workspace, the artifacts, views, points and the grid's resolution."""
    surface, mesh_art = ws.resolve_input("surface"), ws.resolve_input("mesh")
    ds = Dataset(ws.resolve_input("dataset"))
    grid = GridSDF.load(mesh_art.path)
    points, normals = surface_points(grid, ds, cfg)
    dirs = LightGrid(*cfg.lights).directions.astype(np.float32)
    mesh = trimesh.load(mesh_art.file(f"mesh.{mesh_art.params['format']}"), force="mesh")
    refs = {"mesh": mesh_reference_visibility(mesh)(points, normals, dirs)}
    if ds.gt_mesh_path is not None:
        refs["gt"] = mesh_reference_visibility(trimesh.load(ds.gt_mesh_path, force="mesh"))(points, normals, dirs)
    rows = compare_tracers({"surface": load_surface_sdf(surface.path), "grid": grid}, points, normals, dirs, refs,
                           LTraceParams(iters=cfg.iters))
    return [{"workspace": str(ws.root), "sdf": name, "surface": surface.ref, "mesh": mesh_art.ref,
             "grid_res": int(grid.res), "views": cfg.views, "downscale": cfg.downscale, "points": len(points),
             "lights": f"{cfg.lights[0]}x{cfg.lights[1]}", "iters": cfg.iters, **row} for name, row in rows.items()]
