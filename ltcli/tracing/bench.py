"""``ltrace bench visibility``: L-Tracing settings and baselines scored against exact visibility.

Per scene (built-in synthetic scenes and meshes from the shared data, normalized into the unit
sphere): surface points are the Embree first hits of camera rays from ``ltcli.synth.views``
cameras on the ground-truth (GT) mesh, with its face normals; lights are the 16 x 32 lat-long
texels. The truth is Embree ``OCCLUDED`` on the GT mesh from x + 1e-3 n. L-Tracing runs on the
GT SDF baked into the grid the scene requires (``fit_mesh_grid``: the cube fitted to the mesh, 128^3
unless thin parts need 192^3 or 256^3), the same points. Rows: L-Tracing (both rules)
at 5/10/20/40/80 iterations, adaptive, relaxed, the default rule on the unfitted 128^3 grid over
[-1, 1]^3, the torch reference; volume integration (on a
subset of the points; rays/s measured there); Embree on the GT mesh and on the marching-cubes
mesh of the grid. The two rows whose throughputs are compared (Embree on the marching-cubes mesh and
L-Tracing with the default parameters, converge N=20) are timed as the median of ``speed_repeats``
alternating runs, so load changes on a shared machine hit both alike; every other row is timed
once. Agreement and error rates are over front-facing (traced) pairs; volume
visibility counts as visible above 0.5; mean_vis_abs_err is the mean over points of
|mean-over-texels visibility - truth|.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import skimage.measure
import trimesh

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.io import meshes
from ltcli.lights import LightGrid
from ltcli.rays import camera_rays
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import FIT_RESOLUTIONS, fit_mesh_grid, mesh_to_grid
from ltcli.synth import scenes as synth_scenes
from ltcli.synth.views import train_views
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.mesh import MeshCaster, mesh_visibility
from ltcli.tracing.params import TIMEOUT_OCCLUDED, TIMEOUT_VISIBLE, LTraceParams
from ltcli.tracing.volume import VolumeParams, volume_visibility

DATA_MESHES = ("cow", "rocker-arm")
ITERS = (5, 10, 20, 40, 80)
KEYS = ("scene", "method", "rule", "setting", "iters", "seconds", "rays", "rays_per_s", "agreement",
        "false_visible", "false_occluded", "mean_vis_abs_err", "mean_steps", "timeouts", "grid_res")


@dataclass
class BenchConfig:
    """Sizes of one benchmark run (``quick`` shrinks everything)."""

    views: int = 4
    res: int = 96
    max_points: int = 8000
    volume_points: int = 150
    torch_points: int = 400
    grid_resolutions: tuple[int, ...] = FIT_RESOLUTIONS
    view512: bool = True
    speed_repeats: int = 5

    @staticmethod
    def make(quick: bool) -> "BenchConfig":
        if quick:
            return BenchConfig(views=2, res=48, max_points=1500, volume_points=40, torch_points=150,
                               grid_resolutions=(96,), view512=False, speed_repeats=3)
        return BenchConfig()


@dataclass
class SceneSamples:
    """Surface points (P,3), unit normals (P,3) of one scene, and view 0's pixel of each of its
    first ``n0`` points (for the ablation images)."""

    points: np.ndarray
    normals: np.ndarray
    pix0: np.ndarray
    res: int
    extra: dict = field(default_factory=dict)


def load_scene(name: str, data_root: Path | None) -> trimesh.Trimesh:
    """A built-in synthetic scene's GT mesh, or ``<data>/meshes/<name>.obj`` normalized (+Y up)."""
    if name in synth_scenes.BUILTIN:
        return synth_scenes.gt_mesh(synth_scenes.builtin(name))
    path = (data_root / "meshes" / f"{name}.obj") if data_root is not None else None
    if path is None or not path.is_file():
        raise LtraceError(f"unknown scene {name!r}: not built-in ({', '.join(synth_scenes.BUILTIN)}) "
                          "and no such mesh under <data>/meshes")
    mesh = meshes.load_mesh(path)
    mesh.merge_vertices()
    mesh.apply_transform(synth_scenes.normalization(np.asarray(mesh.vertices, float), "y"))
    return mesh


def sample_points(caster: MeshCaster, cfg: BenchConfig, seed: int = 0) -> SceneSamples:
    """Embree first hits of every pixel ray of ``cfg.views`` training cameras; view 0 kept whole."""
    rng = np.random.default_rng(seed)
    fn = caster.mesh.face_normals
    pts, nrm, pix0 = [], [], None
    for i, v in enumerate(train_views(cfg.views, cfg.res, seed)):
        o, d = camera_rays(Camera.from_dict(v.camera_dict()))
        hit, t, face = caster.first_hit(o, d)
        p = o[hit] + t[hit, None] * d[hit]
        n = fn[face[hit]]
        n = np.where(((n * d[hit]).sum(1) > 0)[:, None], -n, n)
        if i == 0:
            pix0 = np.nonzero(hit)[0]
        else:
            keep = rng.permutation(len(p))[: max(0, (cfg.max_points - len(pix0)) // max(cfg.views - 1, 1))]
            p, n = p[keep], n[keep]
        pts.append(p)
        nrm.append(n)
    return SceneSamples(np.concatenate(pts).astype(np.float32), np.concatenate(nrm).astype(np.float32),
                        pix0, cfg.res)


def score(vis: np.ndarray, truth: np.ndarray, traced: np.ndarray) -> dict:
    """agreement / false_visible / false_occluded over traced pairs, mean-visibility error."""
    v = vis > 0.5
    t = truth.astype(bool)
    n = max(int(traced.sum()), 1)
    return {"agreement": float((v == t)[traced].sum() / n), "false_visible": float((v & ~t)[traced].sum() / n),
            "false_occluded": float((~v & t)[traced].sum() / n),
            "mean_vis_abs_err": float(np.abs(vis.astype(np.float64).mean(1) - t.mean(1)).mean())}


def marching_cubes_mesh(grid: GridSDF) -> trimesh.Trimesh:
    """Zero level set of a grid SDF as a mesh in world coordinates."""
    vals = grid.values.cpu().numpy().transpose(2, 1, 0)  # [x, y, z]
    v, f, _, _ = skimage.measure.marching_cubes(vals, level=0.0, spacing=(grid.voxel,) * 3)
    return trimesh.Trimesh(v - grid.bound, f[:, ::-1], process=False)


def _interleaved_seconds(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median wall-clock seconds of each callable over ``repeats`` rounds that run them in turn."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(max(repeats, 1)):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def _record(scene: str, method: str, rule: str, setting: str, iters: int, seconds: float, rays: int,
            metrics: dict, steps: float = 0.0, timeouts: float = 0.0) -> dict:
    return {"scene": scene, "method": method, "rule": rule, "setting": setting, "iters": iters,
            "seconds": seconds, "rays": rays, "rays_per_s": rays / max(seconds, 1e-9), **metrics,
            "mean_steps": steps, "timeouts": timeouts}


def bench_scene(name: str, mesh: trimesh.Trimesh, cfg: BenchConfig, say: Callable[[str], None]) -> tuple[list[dict], dict]:
    """All rows of one scene, plus the ablation maps of view 0 and the scene's GT SDF grid."""
    caster = MeshCaster(mesh)
    samples = sample_points(caster, cfg)
    pts, nrm = samples.points, samples.normals
    dirs = LightGrid(16, 32).directions.astype(np.float32)
    say(f"{name}: {len(pts)} points x {len(dirs)} lights; baking the GT SDF")
    t0 = time.perf_counter()
    grid, fit = fit_mesh_grid(mesh, resolutions=cfg.grid_resolutions)
    bake_s = time.perf_counter() - t0
    say(f"{name}: GT SDF {fit['res']}^3 over [-{fit['bound']:.3f}, {fit['bound']:.3f}]^3, "
        f"{fit['lost']:.2%} of the chord midpoints lost")
    rows = []
    t0 = time.perf_counter()
    truth_r = mesh_visibility(caster, pts, nrm, dirs)
    sec = time.perf_counter() - t0
    truth, traced = truth_r.vis, truth_r.status != 0
    rays = int(traced.sum())
    rows.append(_record(name, "mesh-gt", "exact", "embree OCCLUDED, GT mesh", 0, sec, rays, score(truth, truth, traced)))
    mc = marching_cubes_mesh(grid)
    mc_caster = MeshCaster(mc)
    mc_r = mesh_visibility(mc_caster, pts, nrm, dirs)
    trace_visibility(grid, pts[:8], nrm[:8], dirs, LTraceParams(), backend="numba")  # compile / load cache
    speed = _interleaved_seconds({
        "mesh": lambda: mesh_visibility(mc_caster, pts, nrm, dirs),
        "ltrace": lambda: trace_visibility(grid, pts, nrm, dirs, LTraceParams(), backend="numba"),
    }, cfg.speed_repeats)
    rows.append(_record(name, "mesh-extracted", "exact", f"embree, marching cubes of the grid ({len(mc.faces)} faces)",
                        0, speed["mesh"], rays, score(mc_r.vis, truth, traced)))
    ablation = {"truth": truth[: len(samples.pix0)].mean(1)}
    settings = [(rule, it, LTraceParams(rule=rule, iters=it)) for rule in ("converge", "paper") for it in ITERS]
    settings += [("converge", 0, LTraceParams(adaptive=1e-3)), ("converge", 20, LTraceParams(relax=1.6)),
                 ("converge", 20, LTraceParams(tail=0))]
    unfitted = mesh_to_grid(mesh, res=cfg.grid_resolutions[0], bound=1.0)
    for rule, it, p, g, setting in [(*st, grid, _setting(st[2])) for st in settings] + \
            [("converge", 20, LTraceParams(), unfitted, f"N=20, unfitted {unfitted.res}^3 grid over [-1, 1]^3")]:
        t0 = time.perf_counter()
        r = trace_visibility(g, pts, nrm, dirs, p, backend="numba")
        sec = speed["ltrace"] if g is grid and p == LTraceParams() else time.perf_counter() - t0
        tout = float(np.isin(r.status[traced], (TIMEOUT_VISIBLE, TIMEOUT_OCCLUDED)).mean())
        rows.append(_record(name, "ltrace", rule, setting, it, sec, r.rays, score(r.vis, truth, traced),
                            float(r.steps[traced].mean()), tout))
        if setting in ("N=20", "N=40", "N=80"):
            ablation[f"{rule}_{it}"] = r.vis[: len(samples.pix0)].mean(1)
        say(f"{name}: ltrace {rule} {setting}: agreement {rows[-1]['agreement']:.4f}")
    sub = slice(0, cfg.torch_points)
    t0 = time.perf_counter()
    r = trace_visibility(grid, pts[sub], nrm[sub], dirs, LTraceParams(), backend="torch")
    sec = time.perf_counter() - t0
    rows.append(_record(name, "ltrace-torch", "converge", "N=20, torch reference (subset)", 20, sec, r.rays,
                        score(r.vis, truth[sub], traced[sub]), float(r.steps[traced[sub]].mean())))
    sub = slice(0, cfg.volume_points)
    t0 = time.perf_counter()
    v = volume_visibility(grid, pts[sub], nrm[sub], dirs, VolumeParams())
    sec = time.perf_counter() - t0
    rows.append(_record(name, "volume", "neus s=100", "64+128 samples (subset)", 192, sec, int(traced[sub].sum()),
                        score(v, truth[sub], traced[sub])))
    say(f"{name}: volume: agreement {rows[-1]['agreement']:.4f}")
    for row in rows:
        row.update(grid_bake_s=bake_s, grid_res=fit["res"], grid_bound=fit["bound"], grid_lost=fit["lost"])
    return rows, {"maps": ablation, "pix": samples.pix0, "res": samples.res, "grid": grid}


def _setting(p: LTraceParams) -> str:
    """The benchmark's label of an L-Tracing setting."""
    if p.adaptive:
        return "adaptive q=1e-3"
    if p.relax > 1:
        return f"relax {p.relax}"
    return f"N={p.iters}" + (", no tail check" if p.tail == 0 and p.rule == "converge" else "")


def bench_view512(grid: GridSDF, say: Callable[[str], None]) -> dict:
    """One 512 x 512 view x 512 lights end to end on a scene's GT SDF grid: camera sphere tracing +
    L-Tracing@20 (target <= 60 s on this 2-core machine)."""
    from ltcli.tracing.camera import trace_surface

    view = train_views(1, 512, 0)[0]
    o, d = camera_rays(Camera.from_dict(view.camera_dict()))
    dirs = LightGrid(16, 32).directions.astype(np.float32)
    trace_visibility(grid, np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32), dirs, LTraceParams())
    t0 = time.perf_counter()
    hit, _, p, n = trace_surface(grid, o, d)
    t_cam = time.perf_counter() - t0
    r = trace_visibility(grid, p[hit], n[hit], dirs, LTraceParams())
    sec = time.perf_counter() - t0
    say(f"view512: {int(hit.sum())} hit pixels, camera {t_cam:.1f} s, total {sec:.1f} s")
    return {"method": "ltrace-view512", "seconds": sec, "camera_seconds": t_cam, "rays": r.rays,
            "rays_per_s": r.rays / max(sec - t_cam, 1e-9), "hit_pixels": int(hit.sum())}


def write_outputs(rows: list[dict], ablations: dict, out: Path) -> list[Path]:
    """results.md / .csv / .json, pareto.png and ablation_<scene>.png under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.json", out / "results.csv", out / "results.md", out / "pareto.png"]
    files[0].write_text(json.dumps(rows, indent=1))
    with open(files[1], "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(KEYS), extrasaction="ignore")
        wr.writeheader()
        wr.writerows([r for r in rows if "scene" in r])
    files[2].write_text(markdown_table(rows))
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for (method, rule), mark in (("ltrace", "converge"), "o"), (("ltrace", "paper"), "s"), \
            (("volume", "neus s=100"), "^"), (("mesh-extracted", "exact"), "D"), (("ltrace-torch", "converge"), "v"):
        sel = [r for r in rows if r.get("method") == method and r.get("rule") == rule]
        if sel:
            ax.scatter([1e6 / r["rays_per_s"] for r in sel], [max(1 - r["agreement"], 1e-5) for r in sel],
                       marker=mark, label=f"{method} {rule}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds per million shadow rays")
    ax.set_ylabel("1 - agreement with exact visibility")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(files[3], dpi=120)
    plt.close(fig)
    for scene, ab in ablations.items():
        files.append(out / f"ablation_{scene}.png")
        _ablation_png(files[-1], ab, plt)
    return files


def _ablation_png(path: Path, ab: dict, plt) -> None:
    """Mean visibility of view 0 at 20/40/80 iterations per rule, |20 - 80|, and the truth."""
    res, pix, maps = ab["res"], ab["pix"], ab["maps"]

    def img(v: np.ndarray) -> np.ndarray:
        im = np.full(res * res, np.nan)
        im[pix] = v
        return im.reshape(res, res)

    fig, axes = plt.subplots(2, 5, figsize=(15, 6.4))
    for row, rule in enumerate(("paper", "converge")):
        cols = [(f"{rule} N={n}", img(maps[f"{rule}_{n}"]), (0, 1)) for n in (20, 40, 80)]
        cols.append((f"|N=20 - N=80| x5", img(np.abs(maps[f"{rule}_20"] - maps[f"{rule}_80"]) * 5), (0, 1)))
        cols.append(("exact (Embree, GT mesh)", img(maps["truth"]), (0, 1)))
        for ax, (title, im, lim) in zip(axes[row], cols):
            ax.imshow(im, vmin=lim[0], vmax=lim[1], cmap="magma")
            ax.set_title(title, fontsize=9)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown_table(rows: list[dict]) -> str:
    """The benchmark table as markdown."""
    head = ["scene", "method", "rule", "setting", "seconds", "rays", "Mrays/s", "agreement", "false vis",
            "false occ", "mean vis err", "steps", "timeouts"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "scene" not in r:
            continue
        lines.append("| " + " | ".join([r["scene"], r["method"], r["rule"], r["setting"], f"{r['seconds']:.3f}",
                                        str(r["rays"]), f"{r['rays_per_s'] / 1e6:.2f}", f"{r['agreement']:.4f}",
                                        f"{r['false_visible']:.4f}", f"{r['false_occluded']:.4f}",
                                        f"{r['mean_vis_abs_err']:.4f}", f"{r['mean_steps']:.1f}",
                                        f"{r['timeouts']:.4f}"]) + " |")
    for r in rows:
        if r.get("method") == "ltrace-view512":
            lines.append(f"\nOne 512x512 view x 512 lights: {r['seconds']:.1f} s total ({r['camera_seconds']:.1f} s "
                         f"camera tracing, {r['hit_pixels']} hit pixels, {r['rays']} shadow rays).")
    return "\n".join(lines) + "\n"
