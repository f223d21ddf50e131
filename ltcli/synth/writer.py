"""Write a synthetic dataset folder in NeRFactor's per-view layout (``ltrace synth``).

Layout of OUT. All images are res x res RGBA with *straight* (un-premultiplied) color and
alpha = coverage, in EXR and PNG alike (the NeRFactor reader composites them so). EXR is linear
half float (depth: float32); PNG color is sRGB-encoded except normal.png and depth.png, which
store values linearly::

    synth.json                      options, variant, spp, max_depth, probes, OLAT texels, timings
    train_XXX/ val_XXX/ test_XXX/
        metadata.json               NeRFactor camera fields (cam_transform_mat: OpenGL c2w, 16
                                    comma-separated row-major numbers; cam_angle_x; imh; imw) plus
                                    "camera" (ltrace OpenCV Camera dict), envmap, spp, variant, ...
        rgba.exr / rgba.png         radiance under the training probe, alpha = coverage
        albedo.exr / albedo.png     Mitsuba's albedo AOV (linear RGB; PNG straight alpha, sRGB);
                                    albedo, normal and depth share the AOV pass's alpha
        normal.exr / normal.png     world-space shading normal (EXR: unit n, PNG: (n + 1) / 2)
        depth.exr / depth.png       Y = OpenCV camera-space z-depth (world units), 0 off the object;
                                    the PNG maps the unit sphere's depth range [2, 4] to [1, 0]
        rgba_<probe>.exr/.png       (val/test) relit under each test probe
        rgba_olat_<k>.exr/.png      (val/test) lit by light texel k = row * 32 + col of 16x32 only
    gt/mesh.ply                     the scene's closed mesh, world frame of the renders
    gt/light.exr / .png             the training probe (lat-long, ltcli.lights convention)
    gt/light_16x32.exr / .png       the training probe area-resampled to the 16x32 light grid
    gt/material.json                parts, BSDFs, roughness, albedo ranges, normalization

``oracle`` (``ltrace synth --oracle``) makes a scene that ltrace's factorization model represents
exactly: every part Lambertian (Mitsuba ``diffuse``, albedo = the part's per-vertex albedo) and
the training light piecewise constant on the 16x32 grid (``sky.oracle_light`` nearest-upsampled
by ``sky.grid_probe``), so gt/light_16x32.exr *is* the light. Combine with ``direct_only``.

Everything is written into a temporary folder beside OUT and renamed at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli import lights
from ltcli.errors import LtraceError
from ltcli.io import exr, images, meshes, probes
from ltcli.synth import scenes, sky
from ltcli.synth.render import DEFAULT_MAX_DEPTH, DIRECT_MAX_DEPTH, Frame, Renderer
from ltcli.synth.variant import chosen_variant
from ltcli.synth.views import DISTANCE, View, circle_views, nerfactor_metadata, train_views

FORMAT_VERSION = 1
DEFAULT_SPP = 64
#: OLAT texels (row, col) of the 16x32 grid, in the order they are used: upper hemisphere,
#: elevations 51 and 28 deg, spread in azimuth.
OLAT_TEXELS = [(3, 4), (5, 12), (3, 20), (5, 28), (4, 0), (6, 8), (4, 16), (6, 24)]
PROBE_SUFFIXES = (".exr", ".hdr")


@dataclass(frozen=True)
class SynthOptions:
    """What to render. Exactly one of ``scene`` (a built-in name) and ``mesh`` (a file)."""

    scene: str | None = "blocks"
    mesh: str | None = None
    mesh_up: str = "y"
    probe: str | None = None          # training probe file; None = the procedural sky
    views: int = 100                  # train views
    eval_views: int = 8               # val views and test views (each)
    res: int = 128
    spp: int = DEFAULT_SPP
    test_probes: str | None = None    # folder of .exr/.hdr probes for relit val/test views
    olat: int = 4                     # OLAT texels rendered for val/test views
    direct_only: bool = False
    oracle: bool = False              # Lambertian parts under a light that is piecewise constant on 16x32
    seed: int = 0


def _straight(x: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Un-premultiply (H, W, C) by coverage (H, W); 0 where nothing was hit."""
    a = alpha[..., None]
    return np.where(a > 1e-6, x / np.maximum(a, 1e-6), 0.0).astype(np.float32)


def _write_pair(folder: Path, stem: str, premultiplied: np.ndarray, alpha: np.ndarray) -> None:
    """``stem.exr`` (linear) and ``stem.png`` (sRGB), both RGBA with straight color."""
    rgba = np.dstack([_straight(premultiplied, alpha), alpha])
    exr.write_rgb_exr(folder / f"{stem}.exr", rgba, half=True, preview=False)
    images.write_png(folder / f"{stem}.png", rgba)


def _write_view(folder: Path, view: View, frame: Frame) -> None:
    """The training-probe render and the AOVs of one view."""
    assert frame.albedo is not None and frame.normal is not None and frame.position is not None
    assert frame.aov_alpha is not None
    _write_pair(folder, "rgba", frame.rgb, frame.alpha)
    a = frame.aov_alpha
    _write_pair(folder, "albedo", frame.albedo, a)
    n = _straight(frame.normal, a)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    exr.write_rgb_exr(folder / "normal.exr", np.dstack([n, a]), half=True, preview=False)
    images.write_png(folder / "normal.png", np.dstack([np.where(a[..., None] > 0, (n + 1) / 2, 0), a]),
                     srgb_encode=False)
    p = _straight(frame.position, a)
    z = np.where(a > 1e-6, (p - view.c2w[:3, 3]) @ view.c2w[:3, 2], 0.0).astype(np.float32)
    exr.write_rgb_exr(folder / "depth.exr", z, preview=False)
    near, far = DISTANCE - 1.0, DISTANCE + 1.0                          # the unit sphere's depth range
    images.write_png(folder / "depth.png", np.dstack([np.clip((far - z) / (far - near), 0, 1), a]),
                     srgb_encode=False)


def _load_test_probes(folder: str | None) -> dict[str, np.ndarray]:
    if folder is None:
        return {}
    d = Path(folder)
    if not d.is_dir():
        raise LtraceError(f"--test-probes {d}: not a folder")
    files = sorted(f for f in d.iterdir() if f.suffix.lower() in PROBE_SUFFIXES)
    if not files:
        raise LtraceError(f"--test-probes {d}: no .exr or .hdr probes in it")
    return {f.stem: probes.read_probe(f) for f in files}


def _validate(o: SynthOptions) -> None:
    if (o.scene is None) == (o.mesh is None):
        raise LtraceError("give exactly one of --scene NAME and --mesh FILE")
    if o.scene is not None and o.scene not in scenes.BUILTIN:
        raise LtraceError(f"unknown built-in scene {o.scene!r} (one of {', '.join(scenes.BUILTIN)})")
    for name, v, lo in (("--views", o.views, 1), ("--eval-views", o.eval_views, 0), ("--res", o.res, 8),
                        ("--spp", o.spp, 1), ("--olat", o.olat, 0)):
        if v < lo:
            raise LtraceError(f"{name} must be >= {lo}, got {v}")
    if o.spp & (o.spp - 1) or (o.spp.bit_length() - 1) % 2:
        raise LtraceError(f"--spp must be a power of 4 (Mitsuba's low-discrepancy sampler): "
                          f"1, 4, 16, 64, 256, 1024, ...; got {o.spp}")
    if o.olat > len(OLAT_TEXELS):
        raise LtraceError(f"--olat must be <= {len(OLAT_TEXELS)}, got {o.olat}")
    if o.res > 4096:
        raise LtraceError(f"--res must be <= 4096, got {o.res}")


def synthesize(out: Path, options: SynthOptions, *, force: bool = False, progress: bool = True) -> Path:
    """Render the dataset described by ``options`` into folder ``out`` (atomically). Returns ``out``."""
    o = options
    _validate(o)
    out = Path(out)
    if out.exists() and not force:
        raise LtraceError(f"{out} already exists (pass --force to replace it)")
    t_start = time.perf_counter()
    if o.scene is not None:
        parts, to_world, watertight = scenes.builtin(o.scene), np.eye(4), True
        scene_name = o.scene
    else:
        parts, to_world, watertight = scenes.user_mesh(Path(o.mesh), o.mesh_up)  # type: ignore[arg-type]
        scene_name = Path(o.mesh).stem  # type: ignore[arg-type]
    probe = probes.read_probe(o.probe) if o.probe else None
    probe_name = Path(o.probe).stem if o.probe else "sky"
    if o.oracle:
        parts = [replace(p, bsdf="diffuse") for p in parts]
        probe = sky.grid_probe(sky.oracle_light(probe=probe))
        probe_name += "-grid16x32"
    elif probe is None:
        probe = sky.procedural_sky()
    test_probes = _load_test_probes(o.test_probes)
    olats = [(r, c, *sky.olat_probe(r, c)) for r, c in OLAT_TEXELS[: o.olat]]
    train = train_views(o.views, o.res, o.seed)
    evals = circle_views("val", o.eval_views, o.res, o.seed) + circle_views("test", o.eval_views, o.res, o.seed)
    max_depth = DIRECT_MAX_DEPTH if o.direct_only else DEFAULT_MAX_DEPTH
    variant = chosen_variant()
    renderer = Renderer(parts, spp=o.spp, max_depth=max_depth)
    t_setup = time.perf_counter() - t_start

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        timings = _render_all(tmp, renderer, train + evals, evals, probe, probe_name, test_probes, olats,
                              o, variant, max_depth, progress)
        gt = tmp / "gt"
        gt.mkdir()
        mesh = scenes.gt_mesh(parts)
        meshes.save_mesh(gt / "mesh.ply", mesh)
        exr.write_rgb_exr(gt / "light.exr", probe, half=False)
        exr.write_rgb_exr(gt / f"light_{lights.DEFAULT_LIGHT_H}x{lights.DEFAULT_LIGHT_W}.exr",
                          probes.resample_probe(probe, lights.DEFAULT_LIGHT_H, lights.DEFAULT_LIGHT_W), half=False)
        material = {"scene": scene_name, "parts": [p.material() for p in parts],
                    "albedo_range": [float(min(p.albedo.min() for p in parts)),
                                     float(max(p.albedo.max() for p in parts))],
                    "watertight": watertight, "to_world": to_world.tolist(),
                    "note": "to_world maps the source mesh frame to the world frame of the renders"}
        (gt / "material.json").write_text(json.dumps(material, indent=1))
        info = {"format": "nerfactor", "ltrace_synth_version": FORMAT_VERSION, "scene": scene_name,
                "options": asdict(o), "variant": variant, "spp": o.spp, "max_depth": max_depth,
                "envmap": probe_name, "test_probes": sorted(test_probes),
                "olat": [{"index": r * lights.DEFAULT_LIGHT_W + c, "row": r, "col": c, "radiance": rad}
                         for r, c, _, rad in olats],
                "splits": {"train": o.views, "val": o.eval_views, "test": o.eval_views},
                "camera_distance": DISTANCE, "watertight": watertight, "mesh_faces": len(mesh.faces),
                "timings_s": {"setup": t_setup, **timings, "total": time.perf_counter() - t_start}}
        (tmp / "synth.json").write_text(json.dumps(info, indent=1))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def _render_all(root: Path, renderer: Renderer, views: list[View], evals: list[View], probe: np.ndarray,
                probe_name: str, test_probes: dict[str, np.ndarray], olats: list, o: SynthOptions,
                variant: str, max_depth: int, progress: bool) -> dict[str, float]:
    """Every render, grouped by probe (one Mitsuba scene per probe). Returns seconds per group."""
    total = len(views) + len(evals) * (len(test_probes) + len(olats))
    timings: dict[str, float] = {}
    columns = (TextColumn("[bold]synth[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn())
    with Progress(*columns, disable=not progress, transient=False) as bar:
        task = bar.add_task(probe_name, total=total)
        t0 = time.perf_counter()
        for i, view in enumerate(views):
            folder = root / view.name
            folder.mkdir()
            frame = renderer.render(view, probe, aovs=True, seed=render_seed(o.seed, 0, i))
            _write_view(folder, view, frame)
            meta = {**nerfactor_metadata(view), "split": view.split, "camera": view.camera_dict(),
                    "envmap": probe_name, "spp": o.spp, "variant": variant, "max_depth": max_depth,
                    "relit": sorted(test_probes) if view.split != "train" else [],
                    "olat": [r * lights.DEFAULT_LIGHT_W + c for r, c, _, _ in olats] if view.split != "train" else []}
            (folder / "metadata.json").write_text(json.dumps(meta, indent=1))
            bar.advance(task)
        timings["train_probe"] = time.perf_counter() - t0
        lit = [(name, img) for name, img in test_probes.items()]
        lit += [(f"olat_{r * lights.DEFAULT_LIGHT_W + c}", img) for r, c, img, _ in olats]
        for p_index, (name, img) in enumerate(lit, start=1):
            t0 = time.perf_counter()
            bar.update(task, description=name)
            for i, view in enumerate(evals):
                frame = renderer.render(view, img, seed=render_seed(o.seed, p_index, i))
                _write_pair(root / view.name, f"rgba_{name}", frame.rgb, frame.alpha)
                bar.advance(task)
            key = "olat" if name.startswith("olat_") else "test_probes"
            timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0
    return timings


def render_seed(seed: int, probe_index: int, view_index: int) -> int:
    """A distinct Mitsuba sampler seed for every (dataset seed, probe, view), < 2^31."""
    return int(np.random.default_rng([seed, probe_index, view_index]).integers(0, 2**31 - 1))
