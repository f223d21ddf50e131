"""The ``ltrace`` command line. The only module that imports typer and ``stages``.

Each command resolves its workspace (``resolve_target``), builds a params dict and calls one
stage's ``run``. Errors derived from ``LtraceError`` print one line and exit 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer

from ltcli.errors import LtraceError, NotBuiltError

if TYPE_CHECKING:
    from ltcli.workspace import Workspace

app = typer.Typer(
    name="ltrace",
    help="Multi-view photos -> relightable model: NeuS surface, L-Tracing light visibility, "
    "albedo/BRDF/light factorization, relighting and evaluation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

TargetArg = typer.Argument(
    None,
    help="Workspace folder, a dataset folder / builtin:NAME (ingested first into runs/<name>), "
    "or nothing for the current workspace.",
    show_default=False,
)
WorkspaceOpt = typer.Option(None, "--workspace", "-w", help="Use this workspace folder explicitly.")
ForceOpt = typer.Option(False, "--force", help="Rerun even when a current artifact with the same parameters exists.")


bench_app = typer.Typer(help="Benchmarks that print tables (speed is measured here, never asserted in tests).",
                        no_args_is_help=True)
app.add_typer(bench_app, name="bench")


def _not_built(stage: str, issue: str) -> None:
    raise NotBuiltError(f"stage '{stage}' is not built yet ({issue}); nothing was written")


def resolve_target(target: Optional[str], workspace: Optional[Path]) -> "Workspace":
    """The workspace a stage command works in.

    - ``target`` is a workspace folder: use it.
    - ``target`` is a dataset folder or ``builtin:NAME``: ingest it first (a cache hit when it is
      already ingested) into ``--workspace`` or ``runs/<folder name>``.
    - no ``target``: ``--workspace``, else the current workspace (the last one used).
    The chosen workspace becomes the current one.
    """
    from ltcli.workspace import Workspace, get_current, set_current

    if target is None:
        ws = Workspace(workspace) if workspace is not None else get_current()
        if not Workspace.is_workspace(ws.root):
            raise LtraceError(f"{ws.root} is not an ltrace workspace")
    elif Workspace.is_workspace(Path(target)):
        ws = Workspace(Path(target))
    else:
        from stages import ingest

        ws = workspace_for_source(target, workspace)
        ingest.run(ws, {"path": target})
    set_current(ws)
    return ws


def workspace_for_source(source: str, workspace: Optional[Path]) -> "Workspace":
    """``--workspace`` if given, else ``runs/<folder name>`` (``runs/<NAME>`` for builtin:NAME?...)."""
    from stages import ingest

    from ltcli.workspace import Workspace, runs_root

    if workspace is not None:
        return Workspace(workspace)
    name = ingest.parse_builtin(source)[0] if source.startswith("builtin:") else Path(source).resolve().name
    return Workspace(runs_root() / name)


# ---------------------------------------------------------------------------- ingest
@app.command("ingest")
def ingest_cmd(
    path: str = typer.Argument(..., help="Dataset folder, or builtin:NAME for a built-in synthetic scene."),
    workspace: Optional[Path] = WorkspaceOpt,
    fmt: Optional[str] = typer.Option(None, "--format", help="Force a reader: blender, nerfactor, dtu, ngp (default: detect)."),
    downscale: int = typer.Option(1, "--downscale", min=1, help="Average N x N pixel blocks (cameras scaled to match)."),
    max_views: Optional[int] = typer.Option(None, "--max-views", min=1, help="Keep at most N views, evenly spaced over the splits."),
    background: str = typer.Option("white", "--background", help="white or black: what images with alpha are composited on."),
    seed: int = typer.Option(0, "--seed", help="Seed of the train/val/test split for formats without splits."),
    holdout: Optional[int] = typer.Option(None, "--holdout", min=0, help="Views each for val and test in formats "
                                          "without splits (DTU, instant-ngp; default max(1, round(views/8)), all train "
                                          "under 3 views); 0 trains on every view (no validation or test scores)."),
    force: bool = ForceOpt,
) -> None:
    """Read a dataset folder (Blender/NeRF-synthetic, NeRFactor, IDR/NeuS DTU, instant-ngp) into a dataset artifact."""
    from stages import ingest

    from ltcli.workspace import set_current

    ws = workspace_for_source(path, workspace)
    art = ingest.run(ws, {"path": path, "format": fmt, "downscale": downscale, "max_views": max_views,
                          "background": background, "seed": seed, "holdout": holdout, "force": force})
    set_current(ws)
    m = art.metrics
    typer.echo(f"{art.path}: {m['format']}, {m['views']} views (train {m['views_train']}, val {m['views_val']}, "
               f"test {m['views_test']}), {m['width']}x{m['height']}, normalization {m['normalization']}")
    for note in m.get("notes", []):
        typer.echo(f"note: {note}")
    typer.echo(f"contact sheet: {art.path / 'contact_sheet.png'}")


@bench_app.command("ingest")
def bench_ingest_cmd(
    data: Optional[Path] = typer.Option(None, "--data", help="Data root (default $LTRACE_DATA or ../shared/data)."),
) -> None:
    """Time `ingest` on lego-400 (every view present), the instant-ngp fox and DTU scan24 (target < 30 s each)."""
    import os
    import tempfile
    import time

    from rich.console import Console
    from rich.table import Table
    from stages import ingest

    from ltcli.workspace import Workspace

    from ltcli.paths import data_root

    root = data or data_root()
    table = Table(title="ltrace bench ingest (target < 30 s wall)")
    for col in ("dataset", "views", "size", "wall s", "cpu s", "img s", "norm s", "load"):
        table.add_column(col, justify="right")
    sets = {"lego-400": "nerf_synthetic_lego_400", "fox": "instant_ngp_fox", "dtu-scan24": "dtu_scan24_neus"}
    for label, name in sets.items():
        src = root / "multiview" / name
        if not src.is_dir():
            table.add_row(label, "absent", "", "", "", "", "", "")
            continue
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="ltrace-bench-") as tmp:
            w0, c0 = time.perf_counter(), time.process_time()
            art = ingest.run(Workspace(Path(tmp)), {"path": str(src), "force": True})
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        m, t = art.metrics, art.manifest["timings"]
        table.add_row(label, str(m["views"]), f"{m['width']}x{m['height']}", f"{wall:.1f}", f"{cpu:.1f}",
                      f"{t.get('images', 0):.1f}", f"{t.get('normalize', 0):.1f}", f"{load:.1f}")
    Console(width=100).print(table)
    typer.echo(f"cpu s: process CPU time (both threads); load: 1-min load average at the start, "
               f"on {os.cpu_count()} cores (wall grows with other work on the machine)")


# ---------------------------------------------------------------------------- fit-surface
@app.command("fit-surface")
def fit_surface_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    preset: str = typer.Option("fast", "--preset", help="fast (dense grid, CPU) or paper (8x256 MLP, 150k steps)."),
    iters: Optional[int] = typer.Option(None, "--iters", min=1, help="Training steps (default: the preset's)."),
    batch_rays: Optional[int] = typer.Option(None, "--batch-rays", min=1, help="Rays per step (default: the preset's)."),
    val_every: Optional[int] = typer.Option(None, "--val-every", min=0, help="Validation render every N steps (0: off)."),
    test_views: int = typer.Option(8, "--test-views", min=0, help="Test views rendered and scored at the end, "
                                   "evenly spaced over the test split."),
    test_curve: bool = typer.Option(False, "--test-curve", help="Also score the test views on the model saved at "
                                    "each validation (test_curve.json: test PSNR/SSIM by fit time)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the initialization and of every random draw."),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda[:N]."),
    from_: Optional[str] = typer.Option(None, "--from", help="Dataset version to fit, e.g. dataset/v002 (default: newest current)."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run of the same parameters from its last checkpoint."),
    force: bool = ForceOpt,
) -> None:
    """Fit a NeuS signed-distance surface and radiance field to the dataset."""
    from stages import fit_surface

    ws = resolve_target(target, workspace)
    art = fit_surface.run(ws, {"preset": preset, "iters": iters, "batch_rays": batch_rays, "val_every": val_every,
                               "test_views": test_views, "test_curve": test_curve, "seed": seed, "device": device,
                               "from": from_,
                               "resume": resume, "force": force})
    m = art.metrics
    psnr = "n/a" if m["test_psnr"] is None else f"{m['test_psnr']:.2f} dB"
    ssim = "n/a" if m["test_ssim"] is None else f"{m['test_ssim']:.4f}"
    typer.echo(f"{art.path}: {m['iters']} steps in {m['wall_s']:.0f} s, test PSNR {psnr}, SSIM {ssim} "
               f"({m.get('test_views', 0)} views)")


@bench_app.command("fit-surface")
def bench_fit_surface_cmd(
    data: Optional[Path] = typer.Option(None, "--data", help="Data root (default $LTRACE_DATA or ../shared/data)."),
    scene: str = typer.Option("nerf_synthetic_lego_400", "--scene", help="Folder under <data>/multiview."),
    downscale: int = typer.Option(2, "--downscale", min=1, help="Ingest downscale (lego-400: 2 -> 200x200, 4 -> 100x100)."),
    preset: str = typer.Option("fast", "--preset", help="fast or paper."),
    iters: Optional[int] = typer.Option(None, "--iters", min=1, help="Training steps (default: the preset's)."),
    batch_rays: Optional[int] = typer.Option(None, "--batch-rays", min=1),
    val_every: int = typer.Option(250, "--val-every", min=1, help="Validation PSNR every N steps (the time curve)."),
    test_views: int = typer.Option(8, "--test-views", min=1, help="Test views scored at each validation, evenly spaced "
                                   "over the test split (lego-400's has 192: a camera path twice round the object)."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch and Numba threads (default: torch's, "
                                          "Numba's: the cores)."),
    overrides: Optional[list[str]] = typer.Option(None, "--set", help="fit-surface parameter fit-surface.KEY=VALUE (VALUE "
                                                  "read as JSON), as in `ltrace run`, e.g. --set "
                                                  "'fit-surface.overrides={\"render.deferred_shading\": true}'."),
    workspace: Optional[Path] = WorkspaceOpt,
) -> None:
    """Fit a surface on a real scene: validation PSNR (one view) and test PSNR/SSIM (``--test-views``
    views) by fit wall time; the test views are scored after the fit, on the model saved at each
    validation."""
    import json
    import os
    import tempfile

    import torch
    from rich.console import Console
    from rich.table import Table
    from stages import fit_surface, ingest

    from ltcli.workspace import Workspace

    sets = _bench_overrides("bench fit-surface", overrides or [], ("fit-surface",))
    if threads is not None:
        _set_threads(threads)
    from ltcli.paths import data_root

    root = data or data_root()
    src = root / "multiview" / scene
    if not src.is_dir():
        raise LtraceError(f"bench fit-surface: no scene folder {src}")
    with tempfile.TemporaryDirectory(prefix="ltrace-bench-") as tmp:
        ws = Workspace(workspace if workspace is not None else Path(tmp))
        ingest.run(ws, {"path": str(src), "downscale": downscale})
        art = fit_surface.run(ws, {"preset": preset, "iters": iters, "batch_rays": batch_rays,
                                   "val_every": val_every, "test_views": test_views, "test_curve": True,
                                   **sets["fit-surface"]})
        history = json.loads((art.path / "history.json").read_text())
        m = art.metrics
    table = Table(title=f"ltrace bench fit-surface: {scene} /{downscale}, preset {preset}, "
                        f"{torch.get_num_threads()} threads" + "".join(f", {k}={json.dumps(v)}"
                                                                       for k, v in sets["fit-surface"].items()))
    for col in ("step", "wall min", "CPU min", "val PSNR dB", f"test PSNR dB ({m['test_views']} views)", "test SSIM"):
        table.add_column(col, justify="right")
    tests = {c["step"]: c for c in m.get("test_curve", [])}
    for h in history:
        if "val_psnr" in h:
            t = tests.get(h["step"])
            scores = ["n/a", "n/a"] if t is None or t["test_psnr"] is None else [f"{t['test_psnr']:.2f}", f"{t['test_ssim']:.4f}"]
            table.add_row(str(h["step"]), f"{h['wall_s'] / 60:.1f}", f"{h['cpu_s'] / 60:.1f}", f"{h['val_psnr']:.2f}", *scores)
    Console().print(table)
    typer.echo(f"test ({m['test_views']} views): PSNR {m['test_psnr']:.2f} dB, SSIM {m['test_ssim']:.4f}; "
               f"{m['iters']} steps in {m['wall_s'] / 60:.1f} min wall, {m['cpu_s'] / 60:.1f} min CPU "
               f"({m['s_per_iter']:.3f} s/step wall) on {m['device']}, load average {os.getloadavg()[0]:.1f}")


# ---------------------------------------------------------------------------- extract-mesh
@app.command("extract-mesh")
def extract_mesh_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    resolution: int = typer.Option(256, "--resolution", min=16, help="Marching-cubes samples per axis."),
    grid_resolution: int = typer.Option(128, "--grid-resolution", min=2, help="Samples per axis of the saved SDF grid."),
    largest_component: bool = typer.Option(False, "--largest-component", help="Keep only the largest connected piece (of what --min-views keeps)."),
    smooth: float = typer.Option(0.0, "--smooth", min=0.0,
                                 help="Gaussian sigma applied to the SDF samples before marching cubes, in "
                                 "normalized-frame units (the scene fits the unit sphere); 0: off. It rounds "
                                 "creases; 0.006 (about half the fast preset's finest SDF voxel) was the default "
                                 "before the bilateral filter."),
    bilateral: int = typer.Option(15, "--bilateral", min=0,
                                  help="Passes of the crease-preserving bilateral filter of the mesh's face normals "
                                  "(then 25 passes moving the vertices to fit them); removes the SDF grid's "
                                  "voxel-scale bumps and keeps edges sharp. 0: off."),
    bilateral_sigma: float = typer.Option(0.3, "--bilateral-sigma",
                                          help="The filter's range sigma on the difference |n_i - n_j| of two face "
                                          "normals (0.52 at 30 degrees apart): neighbours much further apart than "
                                          "this, across a crease, do not average."),
    min_views: int = typer.Option(0, "--min-views", min=0,
                                  help="Keep only the faces at least N training cameras see: 1 drops the surface no "
                                  "image constrains (e.g. the visual hull behind the object), 2-3 also what only one "
                                  "or two views constrain (DTU's hull sheets). 0: keep everything."),
    fmt: str = typer.Option("ply", "--format", help="ply, obj or glb."),
    colors: bool = typer.Option(True, "--colors/--no-colors", help="Vertex colors from the radiance field."),
    original_units: bool = typer.Option(False, "--original-units", help="Also write the mesh in the dataset's original frame and units."),
    from_: Optional[str] = typer.Option(None, "--from", help="Surface version, e.g. surface/v002 (default: newest current)."),
    force: bool = ForceOpt,
) -> None:
    """Extract a mesh (marching cubes) and an SDF grid from the fitted surface, with a turntable PNG and the
    mesh seen from training cameras beside their photos (views.png)."""
    from stages import extract_mesh

    ws = resolve_target(target, workspace)
    art = extract_mesh.run(ws, {"resolution": resolution, "grid_resolution": grid_resolution,
                                "largest_component": largest_component, "smooth": smooth,
                                "bilateral_passes": bilateral, "bilateral_sigma": bilateral_sigma,
                                "min_views": min_views, "format": fmt, "colors": colors,
                                "original_units": original_units, "from": from_, "force": force})
    m = art.metrics
    line = f"{art.path}: {m['vertices']} vertices, {m['faces']} faces"
    if m.get("chamfer_l1") is not None:
        line += (f"; vs GT: Chamfer-L1 {m['chamfer_l1']:.5f} ({m['chamfer_l1_pct']:.3f} % of diagonal), "
                 f"NC {m['normal_consistency']:.4f}, F-score {m['fscore']:.4f}")
    typer.echo(line)


# ---------------------------------------------------------------------------- bench geometry
@bench_app.command("geometry")
def bench_geometry_cmd(
    scenes: str = typer.Option("blocks,thin,glossy,dtu", "--scenes", help="Comma-separated: blocks, thin, glossy (built-in, "
                               "100 views at 128x128), dtu (DTU scan24 under <data>/multiview, no GT mesh)."),
    preset: str = typer.Option("fast", "--preset", help="fit-surface preset."),
    iters: Optional[int] = typer.Option(None, "--iters", min=1, help="fit-surface steps (default: the preset's)."),
    resolution: int = typer.Option(256, "--resolution", min=16, help="Marching-cubes samples per axis."),
    largest_component: bool = typer.Option(False, "--largest-component", help="Keep only the largest piece of each mesh."),
    dtu_downscale: int = typer.Option(8, "--dtu-downscale", min=1, help="Ingest downscale of DTU (8: 200x150)."),
    dtu_holdout: int = typer.Option(0, "--dtu-holdout", min=0, help="DTU views each held out for val and test (0: the "
                                    "mesh from all 13 images, no test PSNR; 2: the seeded 9/2/2 split)."),
    budget_min: float = typer.Option(10.0, "--budget-min", help="Target minutes of fit + mesh per scene (reported)."),
    overrides: Optional[list[str]] = typer.Option(None, "--set", help="Stage parameter STAGE.KEY=VALUE for fit-surface or "
                                                  "extract-mesh (VALUE read as JSON), as in `ltrace run`, e.g. --set "
                                                  "'fit-surface.overrides={\"mask_weight\": 0.5}'."),
    out: Path = typer.Option(Path("runs/bench/geometry"), "--out", help="Folder of the per-scene workspaces (kept: meshes, turntables)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write one record per scene to this JSON file."),
    data: Optional[Path] = typer.Option(None, "--data", help="Data root (default $LTRACE_DATA or ../shared/data)."),
    threads: int = typer.Option(1, "--threads", min=1, help="torch and Numba threads (1: fastest on a loaded 2-core machine)."),
) -> None:
    """Fit + mesh each scene (fresh runs) and score the mesh: Chamfer-L1 (% of the GT bounding diameter),
    normal consistency, F-score at 1 %, test PSNR, wall and CPU seconds; DTU: time and turntable."""
    import json

    from rich.console import Console
    from stages import extract_mesh, fit_surface, ingest

    from ltcli.geometry_bench import SCENES, GeometryBenchConfig, bench_scene, results_table
    from ltcli.paths import data_root
    from ltcli.workspace import Workspace

    names = [s.strip() for s in scenes.split(",") if s.strip()]
    bad = [s for s in names if s not in SCENES]
    if bad or not names:
        raise LtraceError(f"--scenes: unknown {bad or scenes!r} (choose from {', '.join(SCENES)})")
    sets = _bench_overrides("bench geometry", overrides or [], ("fit-surface", "extract-mesh"))
    cfg = GeometryBenchConfig(preset=preset, iters=iters, resolution=resolution, largest_component=largest_component,
                              dtu_downscale=dtu_downscale, dtu_holdout=dtu_holdout, budget_s=60.0 * budget_min,
                              fit_params=sets["fit-surface"], mesh_params=sets["extract-mesh"])
    _set_threads(threads)
    root = data or data_root()
    records = []
    for name in names:
        typer.echo(f"bench geometry: {name} ({threads} threads)")
        records.append(bench_scene(name, Workspace(out / name), root, cfg, ingest.run, fit_surface.run, extract_mesh.run))
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(json.dumps(records, indent=1))
    Console(width=160).print(results_table(records, cfg))
    for r in records:
        typer.echo(f"{r['scene']}: turntable {r['turntable']}, camera views {r['views']}")
        for kind, part in r.get("regions", {}).items():
            typer.echo(f"{r['scene']}: {kind}: {part['gt_share']:.1%} of the GT surface, {part['pred_share']:.1%} "
                       f"of the fitted one; {part['chamfer_l1_pct']:.3f} of the Chamfer % and "
                       f"{part['nc_deficit']:.4f} of the NC deficit")
    typer.echo("wall s grows with other work on the machine (load = 1-min load average at the start of the fit); "
               "CPU s = process CPU time, all threads; Chamfer ± its standard error")


# ---------------------------------------------------------------------------- visibility
@app.command("visibility")
def visibility_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    method: str = typer.Option("ltrace", "--method", help="ltrace (sphere tracing), volume (NeuS integration) or mesh (Embree)."),
    sdf: str = typer.Option("gt-mesh", "--sdf", help="gt-mesh (dataset GT mesh baked to a grid), surface (fitted NeuS) or grid (extract-mesh SDF grid)."),
    views: str = typer.Option("all", "--views", help="Comma-separated splits (train, val, test), all, or view names."),
    shard: str = typer.Option("0/1", "--shard", help="i/n: trace every n-th selected view starting at i."),
    lights: str = typer.Option("16x32", "--lights", help="Light grid HxW (lat-long texels)."),
    downscale: int = typer.Option(1, "--downscale", min=1, help="Trace at 1/k of the image resolution."),
    grid_res: int = typer.Option(128, "--grid-res", min=8, help="Samples per axis of the baked GT-mesh SDF grid."),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda (torch paths; the grid kernel runs on CPU)."),
    iters: int = typer.Option(20, "--iters", min=1, help="L-Tracing steps per shadow ray."),
    rule: str = typer.Option("converge", "--rule", help="converge (ltrace default) or paper (the official code's rule)."),
    eps: float = typer.Option(1e-4, "--eps", help="Hit threshold |f| < eps."),
    offset: float = typer.Option(1e-3, "--offset", help="Arrival offset: visible when the march gets this close to the point."),
    start: Optional[float] = typer.Option(None, "--start", help="Start this far before the point (paper: 0.5); default the bounding sphere."),
    relax: float = typer.Option(1.0, "--relax", help="Over-relaxation factor in [1, 2) (Keinert et al. 2014 fallback)."),
    adaptive: Optional[float] = typer.Option(None, "--adaptive", help="q: per-ray budget from the supplementary bound."),
    lipschitz: float = typer.Option(1.0, "--lipschitz", help="Divide steps by L for fields that are not true distances."),
    radius: float = typer.Option(0.05, "--radius", help="converge rule: marches ending within this distance of the point reached it."),
    delta: float = typer.Option(0.3, "--delta", help="converge rule: tolerance of the tangent-plane test for timeouts."),
    tail: int = typer.Option(32, "--tail", min=0, help="converge rule: a timeout the plane test cannot certify finishes its "
                             "remaining segment in at most this many steps of >= 1/tail of it (0: occluded)."),
    from_: Optional[str] = typer.Option(None, "--from", help="Dataset version, e.g. dataset/v002 (default: newest current)."),
    force: bool = ForceOpt,
) -> None:
    """Light visibility per pixel and light texel by L-Tracing (or volume / mesh baselines)."""
    from rich.progress import Progress

    from stages import visibility

    ws = resolve_target(target, workspace)
    params = {"method": method, "sdf": sdf, "views": views, "shard": shard, "lights": lights, "downscale": downscale,
              "grid_res": grid_res, "device": device, "iters": iters, "rule": rule, "eps": eps, "offset": offset,
              "start": start, "relax": relax, "adaptive": adaptive, "lipschitz": lipschitz, "radius": radius,
              "delta": delta, "tail": tail, "from": from_, "force": force}
    with Progress(transient=True) as prog:
        task = prog.add_task("visibility", total=None)

        def step(name: str, i: int, n: int) -> None:
            prog.update(task, total=n, completed=i, description=f"visibility {name}")

        art = visibility.run(ws, params, progress=step)
    m = art.metrics
    typer.echo(f"{art.path}: {m['views']} views, {m['rays']} shadow rays, {m['rays_per_s'] / 1e6:.2f} M rays/s, "
               f"mean visibility {m['mean_visibility']:.3f} ({m['method']})")


@bench_app.command("visibility")
def bench_visibility_cmd(
    scene: Optional[list[str]] = typer.Option(None, "--scene", help="Scene(s): built-in (blocks, thin, glossy) or a "
                                              "mesh name under <data>/meshes (cow, rocker-arm, ...). Default: all "
                                              "built-ins + cow + rocker-arm (--quick: blocks + cow)."),
    quick: bool = typer.Option(False, "--quick", help="Fewer points, a 96^3 grid, no 512x512 view."),
    json_path: Optional[Path] = typer.Option(None, "--json", help="Also write the records to this JSON file."),
    out: Path = typer.Option(Path("runs/bench/visibility"), "--out", help="Folder for results.md/.csv/.json and PNGs."),
    data: Optional[Path] = typer.Option(None, "--data", help="Data root (default $LTRACE_DATA or ../shared/data)."),
) -> None:
    """L-Tracing (both rules, 5-80 iterations, adaptive, relaxed), volume integration and Embree, scored against
    exact visibility (Embree on the GT mesh); prints the table, writes md/CSV/JSON, a Pareto and ablation PNGs."""
    import json

    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from ltcli.tracing import bench

    from ltcli.paths import data_root

    root = data or data_root()
    root = root if root.is_dir() else None
    present = [m for m in bench.DATA_MESHES if root is not None and (root / "meshes" / f"{m}.obj").is_file()]
    names = list(scene) if scene else (["blocks", *present[:1]] if quick else ["blocks", "thin", "glossy", *present])
    cfg = bench.BenchConfig.make(quick)
    console = Console(width=200)
    rows: list[dict] = []
    ablations: dict = {}
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("bench visibility", total=len(names) + int(cfg.view512))
        for name in names:
            r, ab = bench.bench_scene(name, bench.load_scene(name, root), cfg, console.log)
            rows += r
            ablations[name] = ab
            prog.advance(task)
        if cfg.view512:
            rows.append({"scene_of": names[0], **bench.bench_view512(ablations[names[0]]["grid"], console.log)})
            prog.advance(task)
    table = Table(title=f"ltrace bench visibility ({'quick' if quick else 'full'}; rays = front-facing shadow rays)")
    for col in ("scene", "method", "rule", "setting", "s", "rays", "Mrays/s", "agree", "false vis", "false occ",
                "mean vis err", "steps"):
        table.add_column(col, justify="right")
    for r in rows:
        if "scene" in r:
            table.add_row(r["scene"], r["method"], r["rule"], r["setting"], f"{r['seconds']:.2f}", str(r["rays"]),
                          f"{r['rays_per_s'] / 1e6:.2f}", f"{r['agreement']:.4f}", f"{r['false_visible']:.4f}",
                          f"{r['false_occluded']:.4f}", f"{r['mean_vis_abs_err']:.4f}", f"{r['mean_steps']:.1f}")
    console.print(table)
    for name in names:
        by = {(r["method"], r["rule"], r["setting"]): r for r in rows if r.get("scene") == name}
        lt, pa = by[("ltrace", "converge", "N=20")], by[("ltrace", "paper", "N=20")]
        vol = next(r for k, r in by.items() if k[0] == "volume")
        mc = next(r for k, r in by.items() if k[0] == "mesh-extracted")
        nt = by[("ltrace", "converge", "N=20, no tail check")]
        uf = next(r for k, r in by.items() if k[2].startswith("N=20, unfitted"))
        console.print(f"{name}: L-Tracing@20 agreement {lt['agreement']:.4f} (paper rule {pa['agreement']:.4f}, "
                      f"no tail check {nt['agreement']:.4f}, unfitted grid {uf['agreement']:.4f}; "
                      f"GT SDF {lt['grid_res']}^3); "
                      f"{lt['rays_per_s'] / vol['rays_per_s']:.0f}x volume integration; "
                      f"{lt['rays_per_s'] / mc['rays_per_s']:.2f}x Embree on the extracted mesh")
    for r in rows:
        if r.get("method") == "ltrace-view512":
            console.print(f"one 512x512 view x 512 lights: {r['seconds']:.1f} s (target <= 60 s)")
    files = bench.write_outputs(rows, ablations, out)
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps([r for r in rows if "scene" in r], indent=1))
        files.append(json_path)
    console.print("wrote " + ", ".join(str(f) for f in files))


@bench_app.command("surface-visibility")
def bench_surface_visibility_cmd(
    workspaces: list[Path] = typer.Argument(..., help="Workspaces with a current surface and mesh (e.g. those of "
                                            "`ltrace bench geometry`: runs/bench/geometry/blocks)."),
    views: int = typer.Option(2, "--views", min=1, help="Training views (evenly spread) whose camera-ray hits are the points."),
    downscale: int = typer.Option(2, "--downscale", min=1, help="Those views at 1/k of their size."),
    lights: str = typer.Option("16x32", "--lights", help="Light grid HxW (lat-long texels)."),
    iters: int = typer.Option(20, "--iters", min=1, help="L-Tracing steps per shadow ray."),
    threads: int = typer.Option(2, "--threads", min=1, help="torch and Numba threads."),
    json_path: Optional[Path] = typer.Option(None, "--json", help="Also write the records to this JSON file."),
) -> None:
    """L-Tracing on the fitted NeuS surface (torch) against the same surface's extract-mesh SDF grid (Numba): time
    and agreement with each other and with exact rays on the extracted and the ground-truth mesh."""
    import json

    from rich.console import Console
    from rich.table import Table

    from ltcli.lights import LightGrid
    from ltcli.tracing.surface_bench import SurfaceBenchConfig, bench_workspace
    from ltcli.workspace import Workspace

    try:
        grid = LightGrid.parse(lights)
    except ValueError as exc:
        raise LtraceError(str(exc)) from None
    for w in workspaces:
        if not Workspace.is_workspace(w):
            raise LtraceError(f"{w} is not a workspace")
    _set_threads(threads)
    cfg = SurfaceBenchConfig(views=views, downscale=downscale, lights=(grid.h, grid.w), iters=iters)
    console = Console(width=200)
    rows = []
    for w in workspaces:
        console.log(f"bench surface-visibility: {w}")
        rows += bench_workspace(Workspace(w), cfg)
    table = Table(title=f"ltrace bench surface-visibility: L-Tracing@{iters}, {views} train views at 1/{downscale}, "
                        f"{lights} lights, {threads} threads (agreement over the front-lit pairs)")
    for col in ("workspace", "SDF", "tracer", "points", "rays", "s", "M rays/s", "steps", "vs extracted mesh",
                "vs GT mesh", "vs the other SDF"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(Path(r["workspace"]).name, f"{r['sdf']}" + (f" {r['grid_res']}^3" if r["sdf"] == "grid" else ""),
                      r["tracer"], str(r["points"]), str(r["rays"]), f"{r['seconds']:.2f}",
                      f"{r['rays_per_s'] / 1e6:.3f}", f"{r['mean_steps']:.1f}", f"{r['agree']['mesh']:.4f}",
                      f"{r['agree']['gt']:.4f}" if "gt" in r["agree"] else "n/a",
                      f"{next(iter(r['agree_with'].values())):.4f}")
    console.print(table)
    for w in dict.fromkeys(r["workspace"] for r in rows):
        s, g = (next(r for r in rows if r["workspace"] == w and r["sdf"] == k) for k in ("surface", "grid"))
        console.print(f"{Path(w).name}: the grid traces {g['rays_per_s'] / s['rays_per_s']:.0f}x faster; its agreement "
                      "with exact rays, against the surface's: " + ", ".join(
                          f"{'on the extracted mesh' if k == 'mesh' else 'on the GT mesh'} {g['agree'][k] - s['agree'][k]:+.4f}"
                          for k in s["agree"]))
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(rows, indent=1))
        console.print(f"wrote {json_path}")


# ---------------------------------------------------------------------------- factorize
@app.command("factorize")
def factorize_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    brdf: str = typer.Option("ggx", "--brdf", help="lambert, ggx (analytic, per-point roughness/specular), "
                             "latent (learned prior) or auto (cheapest model that validates within 10 %)."),
    preset: str = typer.Option("fast", "--preset", help="fast (1500 iters x 1024 rays) or paper (5000 x 2048, lr 5e-3)."),
    iters: Optional[int] = typer.Option(None, "--iters", min=1, help="Iterations (default: the preset's)."),
    rays: Optional[int] = typer.Option(None, "--rays", min=1, help="Surface samples per iteration (default: the preset's)."),
    weights: str = typer.Option("paper", "--weights", help="Smoothness/TV weights: paper (L-Tracing code) or nerfactor."),
    albedo_smooth: Optional[float] = typer.Option(None, "--albedo-smooth", min=0, help="Override the albedo smoothness weight."),
    brdf_smooth: Optional[float] = typer.Option(None, "--brdf-smooth", min=0, help="Override the BRDF smoothness weight."),
    jitter: Optional[float] = typer.Option(None, "--jitter", min=0, help="Override the point jitter std (scene units)."),
    prior: Optional[Path] = typer.Option(None, "--prior", help="BRDF prior folder (default: the shipped one)."),
    visibility_online: Optional[str] = typer.Option(None, "--visibility-online", help="ltrace|volume: recompute "
                                                    "visibility per batch from the visibility artifact's SDF (L-Tracing "
                                                    "or NeuS volume integration) instead of reading its maps."),
    online_backend: str = typer.Option("auto", "--online-backend", help="L-Tracing backend of --visibility-online "
                                       "ltrace: auto (Numba on a grid SDF), numba or torch."),
    seed: int = typer.Option(0, "--seed"),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda[:N] (default: cuda when present)."),
    from_: Optional[str] = typer.Option(None, "--from", help="Visibility version, e.g. visibility/v002 (default: newest current)."),
    force: bool = ForceOpt,
) -> None:
    """Factorize albedo, BRDF and lighting from the surface and its visibility."""
    from stages import factorize

    ws = resolve_target(target, workspace)
    art = factorize.run(ws, {"brdf": brdf, "preset": preset, "iters": iters, "rays": rays, "weights": weights,
                             "albedo_smooth": albedo_smooth, "brdf_smooth": brdf_smooth, "jitter": jitter,
                             "prior": str(prior) if prior else None, "visibility_online": visibility_online,
                             "online_backend": online_backend, "seed": seed, "device": device,
                             "from": from_, "force": force})
    m = art.metrics
    parts = [f"{k} {m[k]:.2f}" for k in ("rerender_psnr", "albedo_psnr_raw", "albedo_psnr_aligned", "light_corr")
             if k in m]
    typer.echo(f"{art.path}: brdf {m['brdf_model']}, {', '.join(parts)}, {m['wall_s']:.0f} s")
    for step in m.get("auto", {}).get("steps", []):
        typer.echo(f"auto: {step}")


@bench_app.command("factorize")
def bench_factorize_cmd(
    scene: str = typer.Option("blocks", "--scene", help="Built-in scene, rendered as an oracle (Lambertian, light "
                              "piecewise constant on 16x32, direct light only)."),
    views: int = typer.Option(24, "--views", min=1, help="Train views."),
    eval_views: int = typer.Option(4, "--eval-views", min=1, help="Val views (scored) and test views."),
    res: int = typer.Option(128, "--res", min=8, help="Image size, px."),
    spp: int = typer.Option(256, "--spp", help="Samples per pixel (a power of 4)."),
    iters: Optional[int] = typer.Option(None, "--iters", min=1, help="Oracle fit iterations (default: the fast preset's)."),
    albedo_smooth: Optional[float] = typer.Option(None, "--albedo-smooth", min=0, help="Also fit the oracle with this "
                                                  "albedo smoothness weight (an extra row; the paper's is 0.005)."),
    jitter: Optional[float] = typer.Option(None, "--jitter", min=0, help="Point jitter std of that extra row (paper: 0.01)."),
    threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads (1: no oversubscription on a shared CPU)."),
    oracle: bool = typer.Option(True, "--oracle/--no-oracle", help="Ceiling + fit on exact (Embree) visibility."),
    online: bool = typer.Option(True, "--online/--no-online", help="LT vs VI: the same factorization with visibility "
                                "recomputed per batch by L-Tracing@20 (Numba, torch) and by volume integration."),
    online_iters: int = typer.Option(150, "--online-iters", min=1, help="Iterations of each online run."),
    online_rays: int = typer.Option(256, "--online-rays", min=1, help="Samples per iteration of each online run."),
    out: Path = typer.Option(Path("runs/bench/factorize"), "--out", help="Workspace + results.md/.json folder."),
) -> None:
    """Oracle check (ceiling, albedo / re-render PSNR, light correlation) and the LT vs VI table."""
    import os
    import time

    from rich.console import Console
    from rich.table import Table
    from stages import factorize, ingest, visibility

    from ltcli.dataset import Dataset
    from ltcli.factorize.bench import shading_ceiling, speed_ratio, write_results
    from ltcli.synth import ensure_builtin
    from ltcli.workspace import Workspace

    import torch

    torch.set_num_threads(threads)
    folder = ensure_builtin(scene, views=views, eval_views=eval_views, res=res, spp=spp, direct_only=True, olat=0,
                            oracle=True)
    ws = Workspace(out / f"{scene}-oracle")
    ds_art = ingest.run(ws, {"path": str(folder)})
    keys = ("albedo_psnr_aligned", "albedo_psnr_raw", "rerender_psnr", "light_corr")
    sections: dict[str, list[dict]] = {}
    if oracle:
        exact = visibility.run(ws, {"method": "mesh", "sdf": "gt-mesh", "views": "all"})
        ceil = shading_ceiling(Dataset(ds_art), exact.path)
        sections["oracle"] = [{"what": "ceiling: GT albedo + GT light + exact visibility, ltrace shading vs Mitsuba",
                               "rerender_psnr": ceil["psnr"], "worst view": ceil["psnr_min_view"],
                               "radiance ratio": ceil["radiance_ratio"], "samples": ceil["samples"]}]
        variants = [{}] + ([{"albedo_smooth": albedo_smooth, "jitter": jitter}] if albedo_smooth or jitter else [])
        for extra in variants:      # cached when current: the quality, not the time, is the point here
            art = factorize.run(ws, {"brdf": "lambert", "iters": iters, "from": exact.ref, **extra})
            w = ", ".join(f"{k} {v}" for k, v in extra.items() if v is not None) or "paper weights"
            sections["oracle"].append({"what": f"fit: lambert, {art.params['preset']} preset, {w}, {art.ref}",
                                       **{k: art.metrics[k] for k in keys if k in art.metrics},
                                       "s_per_iter": art.metrics["s_per_iter"], "wall_s": art.metrics["wall_s"]})
    if online:
        lt = visibility.run(ws, {"method": "ltrace", "sdf": "gt-mesh", "views": "all", "iters": 20})
        rows = []
        for label, method, backend in (("stored L-Tracing maps", None, "auto"), ("Ours, LT (Numba)", "ltrace", "numba"),
                                       ("Ours, LT (torch)", "ltrace", "torch"), ("Ours, VI (torch)", "volume", "auto")):
            cpu0 = time.process_time()
            art = factorize.run(ws, {"brdf": "lambert", "iters": online_iters, "rays": online_rays, "from": lt.ref,
                                     "visibility_online": method, "online_backend": backend, "force": True})
            m = art.metrics
            rows.append({"run": label, "s_per_iter": m["s_per_iter"],
                         "vis_s_per_iter": m.get("online_vis_s_per_iter", 0.0), "total_s": m["wall_s"],
                         "cpu_s": time.process_time() - cpu0, **{k: m[k] for k in keys[:3] if k in m}})
        sections["LT vs VI"] = speed_ratio(rows)
    load = os.getloadavg()[0]
    header = (f"`ltrace bench factorize --scene {scene} --views {views} --eval-views {eval_views} --res {res} --spp {spp}`"
              f" (oracle, direct light); workspace {ws.root}; 1-min load average at the end {load:.1f} on "
              f"{os.cpu_count()} cores, torch threads {threads}; online runs: {online_iters} iterations x {online_rays} "
              "samples, visibility from the GT-mesh grid SDF (L-Tracing@20: the stored maps' tracer), outputs "
              "scored with the stored maps; s_per_iter / total_s are wall seconds, cpu_s process CPU seconds")
    files = write_results(out, sections, header)
    console = Console(width=200)
    for title, rows in sections.items():
        t = Table(title=f"ltrace bench factorize: {title}")
        cols = list(dict.fromkeys(k for r in rows for k in r))
        for c in cols:
            t.add_column(c)
        for r in rows:
            t.add_row(*[f"{r[c]:.4g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols])
        console.print(t)
    console.print("wrote " + ", ".join(str(f) for f in files))


# ---------------------------------------------------------------------------- relight
@app.command("relight")
def relight_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    probe: list[str] = typer.Option([], "--probe", help="Light probe (EXR/HDR, lat-long 2:1); a bare name is looked "
                                    "up in the current folder, then in $LTRACE_PROBES. Repeat for several."),
    rotate: float = typer.Option(0.0, "--rotate", help="Rotate the probes about +Z by DEG (right-handed: +90 turns +X to +Y)."),
    exposure: str = typer.Option("none", "--exposure", help="none | match-mean | match-learned | paper "
                                 "(see ltcli/relight/exposure.py)."),
    views: str = typer.Option("test", "--views", help="Split to render: train, val or test."),
    olat: Optional[str] = typer.Option(None, "--olat", help="OLAT renders for these texels: indices or row:col, comma-separated."),
    olat_intensity: float = typer.Option(200.0, "--olat-intensity", help="Radiance of an OLAT texel."),
    res: Optional[int] = typer.Option(None, "--res", help="Longest image side in pixels (integer downscale of the views)."),
    lights: Optional[str] = typer.Option(None, "--lights", help="Light grid HxW for the probes (default: the factors' grid)."),
    method: Optional[str] = typer.Option(None, "--method", help="Shadow rays: ltrace, mesh or volume (default: as the factors' visibility)."),
    iters: Optional[int] = typer.Option(None, "--iters", help="L-Tracing steps per shadow ray (default: as the visibility)."),
    from_: Optional[str] = typer.Option(None, "--from", help="Factors version, e.g. factors/v002 (default: newest current)."),
    force: bool = ForceOpt,
) -> None:
    """Relight the factorized model under new HDR probes (EXR + PNG per view and probe, contact sheet)."""
    from stages import relight

    ws = resolve_target(target, workspace)
    art = relight.run(ws, {"probes": probe, "rotate": rotate, "exposure": exposure, "views": views,
                           "olat": olat or [], "olat_intensity": olat_intensity, "res": res, "lights": lights,
                           "method": method, "iters": iters, "from": from_, "force": force})
    m = art.metrics
    for q in m["probes"]:
        clamped = f", {q['negatives_clamped']} negative values clamped" if q["negatives_clamped"] else ""
        typer.echo(f"probe {q['name']}: {q['source_size'][1]}x{q['source_size'][0]} -> {m['light_grid']}, "
                   f"exposure x{q['exposure_scale']:.4g}{clamped}")
    typer.echo(f"{art.path}: {len(m['views'])} views x {len(m['probes'])} probes, "
               f"{m['seconds_per_view']:.1f} s/view; contact sheet {art.path / 'contact_sheet.png'}")


@bench_app.command("relight")
def bench_relight_cmd(
    probe: str = typer.Option("city.exr", "--probe", help="Probe (bare names: current folder, $LTRACE_PROBES, "
                              "then the Blender studio lights under $LTRACE_DATA/probes)."),
    grids: str = typer.Option("8x16,16x32,32x64", "--grids", help="Light grids to compare, comma-separated HxW."),
    reference: str = typer.Option("64x128", "--reference", help="Reference light grid HxW."),
    res: int = typer.Option(64, "--res", min=8, help="Image size in pixels."),
) -> None:
    """What a finer --lights grid buys: PSNR / error vs a fine reference grid, and seconds per view."""
    import os

    from rich.console import Console
    from rich.table import Table

    from ltcli.io.probes import read_probe
    from ltcli.lights import LightGrid
    from ltcli.relight.bench import light_grid_study
    from ltcli.paths import data_root
    from ltcli.relight.probe import PROBES_ENV, resolve_probe

    data = data_root()
    extra = str(data / "probes" / "blender_studiolights")
    os.environ[PROBES_ENV] = os.pathsep.join(x for x in (os.environ.get(PROBES_ENV, ""), extra) if x)
    path = resolve_probe(probe)
    ref = LightGrid.parse(reference)
    rows = light_grid_study(read_probe(path), [(g.h, g.w) for g in map(LightGrid.parse, grids.split(","))],
                            (ref.h, ref.w), res)
    table = Table(title=f"ltrace bench relight: {path.name}, {res}x{res} px, vs {reference}")
    for col in ("grid", "texels", "shadow rays", "s / view", "PSNR dB", "rel. error"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["grid"], str(r["texels"]), str(r["shadow_rays"]), f"{r['seconds']:.2f}",
                      "ref" if r["grid"] == reference else f"{r['psnr']:.2f}", f"{100 * r['rel_err']:.2f} %")
    Console(width=100).print(table)
    typer.echo(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (seconds grow with other work)")


# ---------------------------------------------------------------------------- evaluate
@app.command("evaluate")
def evaluate_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the records (one per scene x method x "
                                            "table x metric) to this JSON file."),
    lpips: str = typer.Option("alex", "--lpips", help="LPIPS backbone: alex, vgg or none (n/a without local weights)."),
    relight: list[str] = typer.Option([], "--relight", help="Relight artifacts to evaluate, e.g. relight/v002 "
                                      "(repeat; default: every current one)."),
    force: bool = ForceOpt,
) -> None:
    """PSNR/SSIM/LPIPS tables for novel views, albedo, relighting, geometry and visibility."""
    from stages import evaluate

    ws = resolve_target(target, workspace)
    art = evaluate.run(ws, {"lpips": lpips, "relight": relight, "json": json_out, "force": force})
    typer.echo(art.file("tables.md").read_text())
    typer.echo(f"{art.path}: tables.md, tables.csv, records.json; LPIPS {art.metrics['lpips']}")


# ---------------------------------------------------------------------------- run
CHAIN = ("ingest", "fit-surface", "extract-mesh", "visibility", "factorize", "relight", "evaluate")


@app.command("run")
def run_cmd(
    target: Optional[str] = TargetArg,
    workspace: Optional[Path] = WorkspaceOpt,
    preset: str = typer.Option("fast", "--preset", help="fast (CPU) or paper (the paper's networks and schedule)."),
    until: Optional[str] = typer.Option(None, "--until", help=f"Stop after this stage ({', '.join(CHAIN)})."),
    probe: Optional[list[str]] = typer.Option(None, "--probe", help="Relight probes (default: every probe the "
                                              "dataset has relit ground truth for, found via $LTRACE_PROBES)."),
    overrides: Optional[list[str]] = typer.Option(None, "--set", help="Stage parameter override STAGE.KEY=VALUE "
                                                  "(VALUE read as JSON when it parses), e.g. --set fit-surface.iters=600."),
    force: bool = ForceOpt,
) -> None:
    """Run every stage of the chain, with cache hits for what is current."""
    import time

    from rich.console import Console
    from rich.table import Table

    from stages import evaluate, extract_mesh, factorize, fit_surface, relight, visibility

    from ltcli.workspace import key_metrics

    if until is not None and until not in CHAIN:
        raise LtraceError(f"--until must be one of {', '.join(CHAIN)}; got {until!r}")
    sets = _parse_overrides(overrides or [])
    console = Console()
    rows: dict[str, list[str]] = {name: [name, "[dim]waiting[/]", "", "", ""] for name in CHAIN}

    def table() -> Table:
        t = Table(title="ltrace run")
        for col in ("stage", "state", "artifact", "wall s", "key metrics"):
            t.add_column(col)
        for r in rows.values():
            t.add_row(*r)
        return t

    def step(name: str, fn) -> None:
        console.rule(f"[bold]{name}[/] (running)")
        before = {a.ref for a in ws.versions(_ARTIFACT_OF[name])}
        t0 = time.perf_counter()
        art = fn()
        if art is None:
            rows[name][1] = "[dim]skipped[/]"
        else:
            cached = art.ref in before
            rows[name][1:] = ["[cyan]cached[/]" if cached else "[green]done[/]", art.ref,
                              f"{time.perf_counter() - t0:.1f}",
                              ", ".join(f"{k}={_fmt(v)}" for k, v in key_metrics(art.stage, art.metrics).items())]
            results[name] = art
        console.print(table())

    results: dict = {}
    console.rule("[bold]ingest[/] (running)")
    t0 = time.perf_counter()
    ws = resolve_target(target, workspace)
    ds_art = ws.resolve_input("dataset")
    rows["ingest"][1:] = ["[green]ready[/]", ds_art.ref, f"{time.perf_counter() - t0:.1f}",
                          ", ".join(f"{k}={_fmt(v)}" for k, v in key_metrics("dataset", ds_art.metrics).items())]
    plan = [
        ("fit-surface", lambda: fit_surface.run(ws, {"preset": preset, **sets["fit-surface"], "force": force})),
        ("extract-mesh", lambda: extract_mesh.run(ws, {**sets["extract-mesh"], "force": force})),
        ("visibility", lambda: visibility.run(ws, {"sdf": "surface", "views": "train", **sets["visibility"],
                                                   "force": force})),
        ("factorize", lambda: factorize.run(ws, {"preset": preset, **sets["factorize"], "force": force})),
        ("relight", lambda: _run_relight(ws, relight, probe, sets["relight"], force)),
        ("evaluate", lambda: evaluate.run(ws, {**sets["evaluate"], "force": force})),
    ]
    for name, fn in plan:
        if until is not None and CHAIN.index(name) > CHAIN.index(until):
            break
        step(name, fn)
    if until == "ingest":
        console.print(table())
    sheets = [results[n].path / "contact_sheet.png" for n in ("relight",) if n in results]
    for sheet in sheets:
        if sheet.exists():
            console.print(f"contact sheet: {sheet}")
    if "evaluate" in results:
        for md in sorted(results["evaluate"].path.glob("*.md")):
            console.print(f"tables: {md}")


_ARTIFACT_OF = {"ingest": "dataset", "fit-surface": "surface", "extract-mesh": "mesh", "visibility": "visibility",
                "factorize": "factors", "relight": "relight", "evaluate": "eval"}


def _parse_overrides(items: list[str]) -> dict[str, dict]:
    """``STAGE.KEY=VALUE`` strings -> {stage: {key: value}} for every stage of the chain."""
    import json

    out: dict[str, dict] = {name: {} for name in CHAIN}
    for item in items:
        key, eq, value = item.partition("=")
        stage, dot, name = key.partition(".")
        if not eq or not dot or stage not in CHAIN or stage == "ingest":
            raise LtraceError(f"--set {item!r}: expected STAGE.KEY=VALUE with STAGE one of "
                              f"{', '.join(CHAIN[1:])}")
        try:
            out[stage][name] = json.loads(value)
        except json.JSONDecodeError:
            out[stage][name] = value
    return out


def _bench_overrides(command: str, items: list[str], stages: tuple[str, ...]) -> dict[str, dict]:
    """:func:`_parse_overrides` for a bench ``command`` that takes ``--set`` for ``stages`` only."""
    sets = _parse_overrides(items)
    if any(sets[k] for k in sets if k not in stages):
        raise LtraceError(f"{command}: --set takes {' or '.join(f'{k}.KEY=VALUE' for k in stages)} only")
    return sets


def _set_threads(threads: int) -> None:
    """torch and Numba (up to its pool) threads."""
    import numba
    import torch

    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


def _run_relight(ws, relight_stage, probes: Optional[list[str]], extra: dict, force: bool):
    """Relight under ``probes``, default the probes the dataset has relit ground truth for
    (``<name>.exr`` / ``<name>.hdr`` resolved like ``--probe``); None when there are none to find."""
    from ltcli.dataset import Dataset
    from ltcli.relight.probe import resolve_probe

    if not probes:
        ds = Dataset(ws.resolve_input("dataset"))
        names = sorted({p for v in ds.split("test") for p in v.relit_probes() if not p.startswith("olat")})
        probes = []
        for name in names:
            for ext in (".exr", ".hdr"):
                try:
                    probes.append(str(resolve_probe(name + ext)))
                    break
                except LtraceError:
                    continue
        if not probes:
            return None
    return relight_stage.run(ws, {"probes": probes, **extra, "force": force})


# ---------------------------------------------------------------------------- eval-chain
@app.command("eval-chain")
def eval_chain_cmd(
    out: Path = typer.Option(Path("reports"), "--out", help="Report folder (replaced as a whole when the chain ends)."),
    runs: Optional[Path] = typer.Option(None, "--runs", help="Workspaces folder (default: $LTRACE_RUNS or runs/, "
                                        "+ /eval); reruns are cache hits."),
    quick: bool = typer.Option(False, "--quick", help="Smoke-test sizes: one tiny scene, tiny lego (well under a minute)."),
    scenes: Optional[str] = typer.Option(None, "--scenes", help="Built-in scenes, comma-separated (default blocks,thin,glossy)."),
    views: Optional[int] = typer.Option(None, "--views", min=1, help="Train views per built-in scene [40]."),
    eval_views: Optional[int] = typer.Option(None, "--eval-views", min=1, help="Val and test views each [2]."),
    res: Optional[int] = typer.Option(None, "--res", min=8, help="Built-in image size, px [64]."),
    spp: Optional[int] = typer.Option(None, "--spp", min=1, help="Mitsuba samples per pixel, a power of 4 [16]."),
    surface_iters: Optional[int] = typer.Option(None, "--surface-iters", min=1, help="NeuS steps, fast preset [800]."),
    mesh_res: Optional[int] = typer.Option(None, "--mesh-res", min=8, help="Marching-cubes resolution [96]."),
    grid_res: Optional[int] = typer.Option(None, "--grid-res", min=8, help="Saved SDF grid resolution [64]."),
    vis_every: Optional[int] = typer.Option(None, "--vis-every", min=1, help="Visibility (and so factorize) on "
                                            "every N-th train view [6]."),
    vis_downscale: Optional[int] = typer.Option(None, "--vis-downscale", min=1, help="Visibility at 1/N of the "
                                                "train views' size, both methods [2]."),
    relight_res: Optional[int] = typer.Option(None, "--relight-res", min=8, help="Relight renders' longest side, px [32]."),
    lt_iters: Optional[int] = typer.Option(None, "--lt-iters", min=1, help="L-Tracing steps [20]."),
    factorize_iters: Optional[int] = typer.Option(None, "--factorize-iters", min=1, help="Factorize steps [300]."),
    probes: Optional[Path] = typer.Option(None, "--probes", help="Folder of test probes (default "
                                          "$LTRACE_DATA/probes/blender_studiolights)."),
    lego: Optional[Path] = typer.Option(None, "--lego", help="NeRF-synthetic folder for novel views (default "
                                        "$LTRACE_DATA/multiview/nerf_synthetic_lego_400)."),
    no_lego: bool = typer.Option(False, "--no-lego", help="Skip the lego novel-view fit."),
    lego_downscale: Optional[int] = typer.Option(None, "--lego-downscale", min=1, help="Lego downscale [4: 100 px]."),
    lego_views: Optional[int] = typer.Option(None, "--lego-views", min=1, help="Lego train views [30]."),
    lego_iters: Optional[int] = typer.Option(None, "--lego-iters", min=1, help="Lego NeuS steps [400]."),
    lpips: Optional[str] = typer.Option(None, "--lpips", help="alex, vgg or none [alex; n/a without local weights]."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch CPU threads [1: no oversubscription "
                                          "on a shared CPU]."),
) -> None:
    """The evaluation chain (make eval): every built-in scene with L-Tracing and volume visibility side
    by side, lego novel views, and the paper's tables in one report folder."""
    import dataclasses
    import shlex

    from stages import evaluate, extract_mesh, factorize, fit_surface, ingest, relight, visibility

    from ltcli.evaluation.chain import FULL, QUICK, run_chain
    from ltcli.paths import data_root
    from ltcli.workspace import runs_root

    given = {"views": views, "eval_views": eval_views, "res": res, "spp": spp, "surface_iters": surface_iters,
             "mesh_res": mesh_res, "grid_res": grid_res, "vis_every": vis_every, "vis_downscale": vis_downscale, "lt_iters": lt_iters,
             "factorize_iters": factorize_iters, "lego_downscale": lego_downscale, "lego_views": lego_views,
             "lego_iters": lego_iters, "lpips": lpips, "relight_res": relight_res, "threads": threads,
             "scenes": tuple(s.strip() for s in scenes.split(",")) if scenes else None,
             "probes": str(probes) if probes else None, "lego": None if no_lego else (str(lego) if lego else None)}
    size = dataclasses.replace(QUICK if quick else FULL, **{k: v for k, v in given.items() if v is not None})
    if no_lego:
        size = dataclasses.replace(size, lego=None)
    fns = {"ingest": ingest.run, "fit-surface": fit_surface.run, "extract-mesh": extract_mesh.run,
           "visibility": visibility.run, "factorize": factorize.run, "relight": relight.run, "evaluate": evaluate.run}
    command = "ltrace " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    run_chain(size.resolved(data_root()), runs or runs_root() / "eval", out, fns, command, log=typer.echo)
    typer.echo((out / "SUMMARY.md").read_text())


# ---------------------------------------------------------------------------- status
@app.command("status")
def status_cmd(
    target: Optional[str] = typer.Argument(None, help="Workspace folder (default: the current one).", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print the same graph as JSON."),
) -> None:
    """Show the stage graph of a workspace: current / stale / missing, versions, key metrics."""
    import json

    from rich.console import Console
    from rich.table import Table

    from ltcli.workspace import Workspace, get_current, key_metrics

    if target is None:
        ws = get_current()
    elif Workspace.is_workspace(Path(target)):
        ws = Workspace(Path(target))
    else:
        raise LtraceError(f"{target} is not an ltrace workspace (no {Path(target) / '.ltrace-workspace'})")
    rows = ws.status()
    if as_json:
        typer.echo(json.dumps({"workspace": str(ws.root), "artifacts": rows}, indent=2))
        return
    table = Table(title=f"ltrace workspace {ws.root}")
    for col in ("stage", "version", "state", "inputs", "key metrics", "wall s"):
        table.add_column(col)
    colors = {"current": "green", "stale": "yellow", "superseded": "dim", "missing": "red"}
    for r in rows:
        metrics = ", ".join(f"{k}={_fmt(v)}" for k, v in key_metrics(r["stage"], r.get("metrics", {})).items())
        inputs = " ".join(r.get("inputs", {}).values())
        wall = r.get("wall_s")
        table.add_row(r["stage"], r["version"] or "-", f"[{colors[r['state']]}]{r['state']}[/]", inputs,
                      metrics, "-" if wall is None else f"{wall:.1f}")
    Console().print(table)


def _fmt(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


# ---------------------------------------------------------------------------- synth
@app.command("synth")
def synth_cmd(
    out: Path = typer.Argument(..., help="Folder to write (NeRFactor layout: train_XXX/, val_XXX/, test_XXX/, gt/)."),
    scene: Optional[str] = typer.Option(None, "--scene", help="Built-in scene: blocks, thin or glossy (default blocks)."),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="Render this OBJ/PLY/GLB instead, normalized into the unit sphere."),
    mesh_up: str = typer.Option("y", "--mesh-up", help="Up axis of --mesh: y or z (rotated to +Z)."),
    probe: Optional[Path] = typer.Option(None, "--probe", help="Training light probe (lat-long EXR/HDR); default: procedural sky."),
    views: int = typer.Option(100, "--views", help="Train views (upper hemisphere)."),
    eval_views: int = typer.Option(8, "--eval-views", help="Val views and test views, each (circular paths)."),
    res: int = typer.Option(128, "--res", help="Image width = height, pixels."),
    spp: int = typer.Option(64, "--spp", help="Samples per pixel, a power of 4 (AOVs use min(spp, 16))."),
    test_probes: Optional[Path] = typer.Option(None, "--test-probes", help="Folder of probes to relight val/test views with."),
    olat: int = typer.Option(4, "--olat", help="OLAT renders (single 16x32 texels) per val/test view, 0-8."),
    direct_only: bool = typer.Option(False, "--direct-only", help="Direct light only (max_depth 2) instead of 4 bounces."),
    oracle: bool = typer.Option(False, "--oracle", help="Lambertian parts under a light piecewise constant on 16x32 "
                                "(what the factorization represents exactly; use with --direct-only)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the camera placement and the samplers."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
) -> None:
    """Render a NeRFactor-style synthetic dataset with Mitsuba 3 (built-in scenes or a user mesh)."""
    import json

    from ltcli.synth import SynthOptions, synthesize

    options = SynthOptions(scene=None if mesh is not None and scene is None else (scene or "blocks"),
                           mesh=None if mesh is None else str(mesh), mesh_up=mesh_up,
                           probe=None if probe is None else str(probe), views=views, eval_views=eval_views,
                           res=res, spp=spp, test_probes=None if test_probes is None else str(test_probes),
                           olat=olat, direct_only=direct_only, oracle=oracle, seed=seed)
    folder = synthesize(out, options, force=force)
    info = json.loads((folder / "synth.json").read_text())
    typer.echo(f"{folder}: {info['scene']}, {views} train + {eval_views} val + {eval_views} test views, "
               f"{res}x{res}, {spp} spp, max_depth {info['max_depth']}, {info['variant']}, "
               f"{info['timings_s']['total']:.1f} s")
    if not info["watertight"]:
        typer.echo("note: the mesh is not closed (watertight); its SDF is defined only through winding numbers")


@bench_app.command("synth")
def bench_synth_cmd(
    views: int = typer.Option(100, "--views", help="Train views."),
    eval_views: int = typer.Option(8, "--eval-views", help="Val and test views, each."),
    res: int = typer.Option(128, "--res", help="Image size, pixels."),
    spp: int = typer.Option(64, "--spp", help="Samples per pixel."),
    scene: str = typer.Option("blocks", "--scene", help="Built-in scene."),
    test_probes: Optional[Path] = typer.Option(None, "--test-probes",
                                               help="Probe folder (default $LTRACE_DATA/probes/blender_studiolights)."),
) -> None:
    """Time `synth` (100 train + 8 val + 8 test views, 128 px, 8 test probes) per Mitsuba variant (target <= 5 min)."""
    from ltcli.synth.bench import bench_synth

    bench_synth(scene=scene, views=views, eval_views=eval_views, res=res, spp=spp, test_probes=test_probes)


# ---------------------------------------------------------------------------- pretrain-brdf
@app.command("pretrain-brdf")
def pretrain_brdf_cmd(
    out: Path = typer.Option(Path("brdf-prior"), "--out", help="Folder for brdf_prior.pt + manifest.json "
                             "(the shipped prior: ltcli/reflectance/prior_weights)."),
    merl: Optional[Path] = typer.Option(None, "--merl", help="Folder of MERL .binary files (default: the analytic family)."),
    steps: int = typer.Option(2000, "--steps", min=1, help="Training steps."),
    samples: int = typer.Option(256, "--samples", min=8, help="Rusinkiewicz samples per material per step."),
    seed: int = typer.Option(0, "--seed"),
    threads: int = typer.Option(1, "--threads", min=1, help="torch CPU threads."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing prior in --out."),
) -> None:
    """Train the BRDF prior (auto-decoder over analytic / MERL reflectances)."""
    from stages import pretrain_brdf

    m = pretrain_brdf.run({"out": str(out), "merl": str(merl) if merl else None, "steps": steps,
                           "samples": samples, "seed": seed, "threads": threads, "force": force})
    typer.echo(f"{out}: {len(m['training_data']['materials'])} materials, {steps} steps, "
               f"final loss {m['final_loss_mean_last_100']:.4g}, {m['wall_s']} s")
    for name, h in m["heldout_latent_fit"].items():
        typer.echo(f"held-out {name}: tau RMSE {h['tau_rmse']:.3f}, rendered error mean "
                   f"{100 * h['render_rel_err_mean']:.1f} % (max {100 * h['render_rel_err_max']:.1f} %)")


def main() -> None:
    """Entry point with one-line errors for LtraceError."""
    try:
        app()
    except LtraceError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
