"""Stage ``visibility``: dataset (+ surface / mesh) -> visibility artifact (docs/contracts.md).

Per view (``views/<view>/``): ``geometry.exr`` (P.x P.y P.z N.x N.y N.z hit, float32, normalized
frame; preview ``geometry.png``: normals), ``vis.exr`` (half ``vis.000`` .. ``vis.{L-1}``,
row-major lat-long texels of ``ltcli.lights``; preview ``vis.png``: the texel mean; attrs
``ltrace.light_h``, ``ltrace.light_w``, ``ltrace.convention``, ``ltrace.method``), ``mean_vis.exr`` + ``.png`` (mean over the texels), ``iters.exr`` + ``.png``
(mean SDF evaluations per traced ray, ``timeouts``: fraction of rays that ran out of steps).

Surfaces (``sdf``): ``gt-mesh`` (the dataset's ground-truth mesh baked into a ``grid_res``^3
exact-SDF grid over [-1.1, 1.1]^3, fast Numba kernel), ``surface`` (the fitted NeuS SDF, torch on its device),
``grid`` (the mesh artifact's ``sdf_grid.npy``, fast kernel). Surface points are camera rays
sphere-traced on that SDF (``method`` ltrace / volume) or Embree first hits on the mesh
(``method`` mesh: the GT mesh with ``sdf=gt-mesh``, else the extracted mesh).
"""

from __future__ import annotations

import time

import numpy as np
import torch
import trimesh

from ltcli.dataset import Dataset, View
from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.io.images import write_png
from ltcli.lights import LightGrid
from ltcli.rays import camera_rays
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import GT_GRID_BOUND, mesh_to_grid
from ltcli.tracing.camera import trace_surface
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.mesh import MeshCaster, mesh_visibility
from ltcli.tracing.params import TIMEOUT_OCCLUDED, TIMEOUT_VISIBLE, LTraceParams
from ltcli.tracing.volume import VolumeParams, volume_visibility
from ltcli.workspace import Artifact, Workspace

METHODS = ("ltrace", "volume", "mesh")
SDFS = ("gt-mesh", "surface", "grid")
LT_KEYS = ("iters", "rule", "eps", "offset", "start", "relax", "adaptive", "lipschitz", "radius", "delta", "tail")
DEFAULTS = {"method": "ltrace", "sdf": "gt-mesh", "views": "all", "shard": "0/1", "lights": "16x32",
            "downscale": 1, "grid_res": 128, "device": "auto",
            **{k: getattr(LTraceParams(), k) for k in LT_KEYS}}
CONVENTION = "latlong +Z up, u=0.5 faces +X (ltcli.lights)"


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"visibility: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None or k in ("start", "adaptive")}}
    if p["method"] not in METHODS:
        raise LtraceError(f"--method must be one of {', '.join(METHODS)}, got {p['method']!r}")
    if p["sdf"] not in SDFS:
        raise LtraceError(f"--sdf must be one of {', '.join(SDFS)}, got {p['sdf']!r}")
    if int(p["downscale"]) < 1 or int(p["grid_res"]) < 8:
        raise LtraceError("--downscale must be >= 1 and --grid-res >= 8")
    try:
        LightGrid.parse(str(p["lights"]))
    except ValueError as exc:
        raise LtraceError(str(exc)) from None
    _shard(str(p["shard"]))
    lt_params(p)  # validates the L-Tracing knobs
    return p


def lt_params(p: dict) -> LTraceParams:
    return LTraceParams(**{k: p[k] for k in LT_KEYS})


def _shard(spec: str) -> tuple[int, int]:
    try:
        i, n = (int(s) for s in spec.split("/"))
    except ValueError:
        raise LtraceError(f"--shard must be i/n (e.g. 0/4), got {spec!r}") from None
    if not 0 <= i < n:
        raise LtraceError(f"--shard {spec}: need 0 <= i < n")
    return i, n


def select_views(ds: Dataset, spec: str, shard: str) -> list[View]:
    """Views named by ``spec`` (comma-separated splits train|val|test, ``all`` or view names, in
    that order), then shard i/n of them."""
    views: list[View] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        got = list(ds.views) if item == "all" else ds.split(item) if item in ("train", "val", "test") \
            else [ds.view(item)]
        views += [v for v in got if v not in views]
    i, n = _shard(shard)
    views = views[i::n]
    if not views:
        raise LtraceError(f"no views selected by --views {spec} --shard {shard}")
    return views


def _device(spec: str) -> torch.device:
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(spec)


def _surface(ws: Workspace, ds: Dataset, p: dict, inputs: dict) -> tuple[SDF | None, MeshCaster | None]:
    """The SDF to trace and, for --method mesh, the mesh caster. Grids stay on the CPU (Numba
    kernel) unless ``device`` is CUDA, where every path runs in torch on the GPU."""
    dev = _device(p["device"])
    if p["sdf"] == "gt-mesh":
        if ds.gt_mesh_path is None:
            raise LtraceError(f"{ds.artifact.ref} has no ground-truth mesh; use --sdf surface or --sdf grid")
        mesh = trimesh.load(ds.gt_mesh_path, force="mesh")
        caster = MeshCaster(mesh) if p["method"] == "mesh" else None
        sdf = None if p["method"] == "mesh" else mesh_to_grid(mesh, res=int(p["grid_res"]), bound=GT_GRID_BOUND)
        return (sdf.to(dev) if sdf is not None and dev.type != "cpu" else sdf), caster
    if p["sdf"] == "surface":
        from ltcli.sdf.neural import load_surface_sdf

        inputs["surface"] = ws.resolve_input("surface")
        sdf = load_surface_sdf(inputs["surface"].path, device=dev)
    else:
        inputs["mesh"] = ws.resolve_input("mesh")
        sdf = GridSDF.load(inputs["mesh"].path).to(dev)  # on CUDA: the torch paths
    caster = None
    if p["method"] == "mesh":
        inputs.setdefault("mesh", ws.resolve_input("mesh"))
        fmt = inputs["mesh"].params["format"]
        caster = MeshCaster(trimesh.load(inputs["mesh"].file(f"mesh.{fmt}"), force="mesh"))
    return sdf, caster


def _points(view: View, p: dict, sdf: SDF | None, caster: MeshCaster | None
            ) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray]:
    """(h, w, hit (h*w,), points (h*w,3), normals (h*w,3)) of a view at 1/downscale resolution."""
    cam = view.camera.scaled(1.0 / int(p["downscale"])) if int(p["downscale"]) > 1 else view.camera
    o, d = camera_rays(cam)
    if p["method"] == "mesh":
        assert caster is not None
        hit, t, face = caster.first_hit(o, d)
        pts = np.where(hit[:, None], o + np.where(hit, t, 0)[:, None] * d, 0).astype(np.float32)
        n = np.zeros_like(pts)
        fn = caster.mesh.face_normals[face[hit]]
        n[hit] = np.where(((fn * d[hit]).sum(1) > 0)[:, None], -fn, fn)
        return cam.height, cam.width, hit, pts, n
    assert sdf is not None
    hit, _, pts, n = trace_surface(sdf, o, d)
    return cam.height, cam.width, hit, pts, n


def _write_view(out, name: str, h: int, w: int, hit: np.ndarray, pts: np.ndarray, nrm: np.ndarray,
                vis: np.ndarray, steps: np.ndarray | None, timeouts: np.ndarray | None, grid: LightGrid,
                method: str) -> None:
    d = out / "views" / name
    d.mkdir(parents=True, exist_ok=True)
    geo = {f"P.{a}": pts[:, i].reshape(h, w) for i, a in enumerate("xyz")}
    geo.update({f"N.{a}": nrm[:, i].reshape(h, w) for i, a in enumerate("xyz")})
    geo["hit"] = hit.astype(np.float32).reshape(h, w)
    exr.write_exr(d / "geometry.exr", geo, half=False)
    write_png(d / "geometry.png", (0.5 * (nrm + 1.0) * hit[:, None]).reshape(h, w, 3), srgb_encode=False)
    full = np.zeros((h * w, grid.n), np.float32)
    full[hit] = vis
    names = exr.texel_channel_names(grid.n)
    attrs = {"ltrace.light_h": grid.h, "ltrace.light_w": grid.w, "ltrace.convention": CONVENTION,
             "ltrace.method": method}
    exr.write_exr(d / "vis.exr", {c: full[:, k].reshape(h, w) for k, c in enumerate(names)}, half=True, attrs=attrs)
    mean = full.mean(1).reshape(h, w)
    exr.write_exr(d / "mean_vis.exr", {"Y": mean}, half=False)
    write_png(d / "mean_vis.png", mean, srgb_encode=False)
    write_png(d / "vis.png", mean, srgb_encode=False)  # preview of the multi-channel vis.exr: its texel mean
    it = np.zeros(h * w, np.float32)
    to = np.zeros(h * w, np.float32)
    if steps is not None and timeouts is not None:
        it[hit], to[hit] = steps, timeouts
    exr.write_exr(d / "iters.exr", {"iters": it.reshape(h, w), "timeouts": to.reshape(h, w)}, half=False)
    write_png(d / "iters.png", it.reshape(h, w) / max(float(it.max()), 1.0), srgb_encode=False)


def run(ws: Workspace, params: dict, progress=None) -> Artifact:
    """Trace the selected views; ``force`` reruns; ``progress(view_name, i, n)`` after each view."""
    params = dict(params)
    force, spec = bool(params.pop("force", False)), params.pop("from", None)
    p = _params(params)
    dataset = ws.resolve_input("dataset", spec)
    ds = Dataset(dataset)
    views = select_views(ds, str(p["views"]), str(p["shard"]))
    grid = LightGrid.parse(str(p["lights"]))
    inputs: dict = {"dataset": dataset}
    sdf, caster = _surface(ws, ds, p, inputs)
    lt = lt_params(p)
    with ws.open_run("visibility", p, inputs=inputs, force=force) as run:
        if run.cached is not None:
            return run.cached
        rays, trace_s, vis_sum, n_hit, n_timeout = 0, 0.0, 0.0, 0, 0
        dirs = grid.directions.astype(np.float32)
        for i, view in enumerate(views):
            with run.timer("points"):
                h, w, hit, pts, nrm = _points(view, p, sdf, caster)
            t0 = time.perf_counter()
            steps = timeouts = None
            if p["method"] == "ltrace":
                assert sdf is not None
                r = trace_visibility(sdf, pts[hit], nrm[hit], dirs, lt)
                vis = r.vis.astype(np.float32)
                traced = np.maximum((r.status != 0).sum(1), 1)
                steps = r.steps.sum(1) / traced
                tmask = np.isin(r.status, (TIMEOUT_VISIBLE, TIMEOUT_OCCLUDED))
                timeouts = tmask.sum(1) / traced
                n_rays, n_timeout = r.rays, n_timeout + int(tmask.sum())
            elif p["method"] == "volume":
                assert sdf is not None
                vp = VolumeParams(start=lt.start, sphere_radius=lt.sphere_radius)
                vis = volume_visibility(sdf, pts[hit], nrm[hit], dirs, vp, device=_device(p["device"]))
                n_rays = int((nrm[hit] @ dirs.T > 0).sum())
            else:
                assert caster is not None
                r = mesh_visibility(caster, pts[hit], nrm[hit], dirs, offset=lt.offset)
                vis, n_rays = r.vis.astype(np.float32), r.rays
            trace_s += time.perf_counter() - t0
            rays += n_rays
            vis_sum += float(vis.sum())
            n_hit += int(hit.sum())
            with run.timer("write"):
                _write_view(run.dir, view.name, h, w, hit, pts, nrm, vis, steps, timeouts, grid, p["method"])
            if progress is not None:
                progress(view.name, i + 1, len(views))
        run.timings["trace"] = trace_s
        run.metrics.update({"views": len(views), "rays": int(rays), "rays_per_s": rays / max(trace_s, 1e-9),
                            "trace_seconds": trace_s, "hit_pixels": n_hit, "method": p["method"],
                            "mean_visibility": vis_sum / max(n_hit * grid.n, 1),
                            "timeout_fraction": n_timeout / max(rays, 1) if p["method"] == "ltrace" else None,
                            "light_h": grid.h, "light_w": grid.w})
    assert run.artifact is not None
    return run.artifact
