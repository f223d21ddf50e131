"""A relight run's payload: every view under the learned light, every probe and every OLAT
texel, written as files (the layout ``stages/relight.py`` documents).

Per view: camera-ray hits (``views.view_hits``), then one ``views.render_view`` for all lights of
the grid (visibility traced and the BRDF evaluated once per view); when the relight grid differs
from the factors' training grid the learned light gets its own pass on the training grid.
Every EXR is linear float32 with an sRGB PNG preview beside it.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli.cameras import Camera
from ltcli.io import exr
from ltcli.lights import LightGrid
from ltcli.relight.exposure import mean_luma
from ltcli.relight.probe import PreparedProbe, olat_light
from ltcli.relight.sheet import contact_sheet, probe_swatch
from ltcli.relight.views import HitsFn, Material, ViewHits, VisibilityFn, render_view


@dataclass
class RelightJob:
    """Everything one relight run needs. ``views``: (name, camera) at the dataset size; ``hits``:
    how a view's surface points are found; ``visibility``: the shadow rays; ``learned``:
    (train_grid.n, 3) learned light; ``probes`` prepared on ``grid`` with one exposure scale each;
    ``olat``: texel indices of ``grid`` lit at ``olat_intensity``; ``res``: longest image side in
    pixels (rendered at the size divided by the nearest integer), None = full size;
    ``background``: (3,) linear colour of pixels off the surface; ``reference``: exact visibility
    (e.g. Embree on the ground-truth mesh) to measure the shadow rays against, or None;
    ``stored(name, camera, train_grid)``: a view's hits and visibility already traced on the
    training grid (``ltcli.relight.stored``), or None to trace."""

    views: list[tuple[str, Camera]]
    hits: HitsFn
    visibility: VisibilityFn | None
    material: Material
    learned: np.ndarray
    train_grid: LightGrid
    grid: LightGrid
    probes: list[PreparedProbe] = field(default_factory=list)
    scales: list[float] = field(default_factory=list)
    olat: list[int] = field(default_factory=list)
    olat_intensity: float = 200.0
    res: int | None = None
    background: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    reference: VisibilityFn | None = None
    stored: Callable[[str, Camera, LightGrid], tuple[ViewHits, np.ndarray] | None] | None = None


def write_image(path: Path, img: np.ndarray) -> None:
    """Linear float32 EXR (RGB, or Y for (H, W)) + sRGB PNG preview, folders made as needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    exr.write_rgb_exr(path, np.ascontiguousarray(img, np.float32))


def downscale_for(cam: Camera, res: int | None) -> int:
    """The integer n the view is divided by so that its longest side is nearest to ``res``."""
    return 1 if res is None else max(1, int(round(max(cam.width, cam.height) / res)))


@contextlib.contextmanager
def _no_timer(name: str) -> Iterator[None]:
    yield


def run_job(job: RelightJob, out: Path,
            timer: Callable[[str], contextlib.AbstractContextManager[None]] = _no_timer) -> dict:
    """Write the payload under ``out``; returns the run's metrics (views, probes, hits, timing)."""
    same_grid = (job.grid.h, job.grid.w) == (job.train_grid.h, job.train_grid.w)
    probe_lights = [q.light * s for q, s in zip(job.probes, job.scales, strict=True)]
    lights = ([job.learned] if same_grid else []) + probe_lights + \
        [olat_light(job.grid, k, job.olat_intensity) for k in job.olat]
    rows: list[list[np.ndarray]] = []
    hit_pixels, n_div, stored_views = 0, 1, 0
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]relight[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=True) as bar:
        task = bar.add_task("views", total=len(job.views))
        for name, cam in job.views:
            n_div = downscale_for(cam, job.res)
            cam = cam.scaled(1.0 / n_div) if n_div > 1 else cam
            bar.update(task, description=f"{name}: surface hits")
            with timer("hits"):
                st = job.stored(name, cam, job.train_grid) if job.stored is not None else None
                hits, vis_train = st if st is not None else (job.hits(name, cam), None)
            stored_views += st is not None
            hit_pixels += int(hits.pixel.shape[0])
            bar.update(task, description=f"{name}: shadow rays + shading")
            with timer("render"):
                r = render_view(hits, job.material, lights, job.grid, job.visibility, job.background,
                                reference=job.reference, stored_vis=vis_train if same_grid else None)
                for k, c in r.vis_counts.items():
                    counts[k] = counts.get(k, 0) + c
                images = r.images
                if not same_grid:
                    images = render_view(hits, job.material, [job.learned], job.train_grid, job.visibility,
                                         job.background, stored_vis=vis_train).images + images
            with timer("write"):
                write_image(out / "novel" / f"{name}.exr", images[0])
                write_image(out / "albedo" / f"{name}.exr", r.albedo)
                write_image(out / "visibility" / f"{name}.exr", r.mean_visibility)
                for q, img in zip(job.probes, images[1:1 + len(job.probes)]):
                    write_image(out / "relit" / q.name / f"{name}.exr", img)
                for k, img in zip(job.olat, images[1 + len(job.probes):]):
                    write_image(out / "olat" / f"{k:04d}" / f"{name}.exr", img)
            rows.append(images[:1 + len(job.probes)])
            bar.advance(task)
    for q, light in zip(job.probes, probe_lights):
        write_image(out / "lights" / f"{q.name}.exr", light.reshape(job.grid.h, job.grid.w, 3))
    width = min(128, max(im.shape[1] for row in rows for im in row))       # swatches as wide as the tiles
    header = [probe_swatch(job.learned, job.train_grid.h, job.train_grid.w, width)] + \
             [probe_swatch(light, job.grid.h, job.grid.w, width) for light in probe_lights]
    contact_sheet(out / "contact_sheet.png", rows, header)
    metrics: dict = {}
    if counts.get("pairs"):
        n = counts["pairs"]
        metrics["visibility_vs_reference"] = {"agreement": counts["agree"] / n, "false_shadow": counts["false_shadow"] / n,
                                              "false_light": counts["false_light"] / n, "pairs": n}
    return metrics | {
        "views": [name for name, _ in job.views],
        "probes": [{"name": q.name, "path": q.path.as_posix(), "source_size": list(q.source_size),
                    "negatives_clamped": q.negatives_clamped, "min_value": q.min_value,
                    "exposure_scale": float(s)} for q, s in zip(job.probes, job.scales)],
        "light_grid": f"{job.grid.h}x{job.grid.w}",
        "hit_pixels": hit_pixels,
        "learned_light_mean_luma": mean_luma(job.learned, job.train_grid),
        "seconds_per_view": (time.perf_counter() - t0) / max(len(job.views), 1),
        "downscale": n_div,
        "views_from_visibility": stored_views,
    }
