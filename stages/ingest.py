"""``ltrace ingest``: a dataset folder (or ``builtin:NAME``) -> a ``dataset`` artifact.

Payload (docs/contracts.md): ``images/<name>.exr`` (linear RGBA; A = coverage; RGB composited
on the background when the source has alpha; float32 for EXR sources, half for 8/16-bit ones:
half's relative error 2^-11 is under 1/18 of the smallest relative 8-bit sRGB step, so nothing
the source holds is lost) with PNG previews (long side <= 1024 px), ``views.json``,
``normalization.json``, ground truth under ``gt/`` (per-view albedo / normal / depth / relit
EXRs; ``gt/mesh.ply`` moved into the normalized frame; ``gt/light.exr`` the light on the light
grid; ``gt/probe.exr`` the full-resolution probe; ``gt/material.json``),
and ``contact_sheet.png`` (views with their masks).

Params (``schemas/dataset.v1.json``): path, format, downscale, max_views, background, seed, and
holdout when given (views each for val and test in formats without splits; absent by default, so
that datasets ingested before it existed keep their cache key).
Work: list views (reader), decode and write images on a 2-thread pool under a rich progress bar,
find the normalization (reader's choice, see ``ltcli.datasets.normalize``), then write cameras
and ground truth in the normalized frame.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli.cameras import Camera
from ltcli.datasets import read_source
from ltcli.datasets.common import evenly_spaced, seeded_split
from ltcli.datasets.load import INTEGER_FORMATS, block_mean, load_gt, load_relit, load_view, write_preview
from ltcli.datasets.normalize import Normalization, axes_meeting_point, mesh_sphere, visual_hull_sphere
from ltcli.datasets.source import SPLITS, SourceScene, SourceView
from ltcli.errors import LtraceError
from ltcli.io import exr, images, meshes
from ltcli.workspace import Artifact, Workspace

BACKGROUNDS = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
DEFAULTS: dict[str, Any] = {"format": None, "downscale": 1, "max_views": None, "background": "white", "seed": 0}
OPTIONAL: tuple[str, ...] = ("holdout",)  # params in the cache key only when given
HOLDOUT_FORMATS = "--holdout applies to formats without splits (dtu, ngp)"
THREADS = 2
SHEET_VIEWS = 24          # views shown on the contact sheet
SHEET_TILE = 128          # thumbnail long side, pixels


def _params(params: dict) -> dict:
    """Defaults filled in and checked; ``path`` made absolute (``builtin:NAME`` kept)."""
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None or k == "path"}}
    unknown = set(p) - set(DEFAULTS) - set(OPTIONAL) - {"path"}
    if unknown:
        raise LtraceError(f"ingest: unknown parameters {sorted(unknown)}")
    if not p.get("path"):
        raise LtraceError("ingest: no dataset path given")
    if not str(p["path"]).startswith("builtin:"):
        p["path"] = str(Path(p["path"]).expanduser().resolve())
    if p["background"] not in BACKGROUNDS:
        raise LtraceError(f"--background must be white or black, got {p['background']!r}")
    if not (isinstance(p["downscale"], int) and p["downscale"] >= 1):
        raise LtraceError(f"--downscale must be an integer >= 1, got {p['downscale']!r}")
    if p["max_views"] is not None and not (isinstance(p["max_views"], int) and p["max_views"] >= 1):
        raise LtraceError(f"--max-views must be an integer >= 1, got {p['max_views']!r}")
    if "holdout" in p:
        if isinstance(p["holdout"], bool) or not (isinstance(p["holdout"], int) and p["holdout"] >= 0):
            raise LtraceError(f"--holdout must be an integer >= 0, got {p['holdout']!r}")
        if str(p["path"]).startswith("builtin:"):          # refused before the scene is synthesized
            raise LtraceError(f"{HOLDOUT_FORMATS}; built-in scenes have their own")
    return p


def _source_root(path: str) -> Path:
    """The folder to read: the path itself, or the folder ``ltcli.synth`` makes for a builtin.

    A builtin takes synthesis options as a query: ``builtin:blocks?views=40&res=64&spp=16``
    (keys of ``ltcli.synth.ensure_builtin``: views, eval_views, res, spp, seed, olat, direct_only,
    test_probes)."""
    if not path.startswith("builtin:"):
        return Path(path)
    try:
        from ltcli.synth import ensure_builtin
    except ImportError:
        raise LtraceError("built-in scenes need the synthetic renderer (ltcli.synth.ensure_builtin), "
                          "which is not available in this install") from None
    name, options = parse_builtin(path)
    return Path(ensure_builtin(name, **options))


_BUILTIN_INT = ("views", "eval_views", "res", "spp", "seed", "olat")


def parse_builtin(path: str) -> tuple[str, dict[str, Any]]:
    """``builtin:NAME?key=value&...`` -> (NAME, typed options); one-line error on unknown keys."""
    from urllib.parse import parse_qsl

    name, _, query = path.split(":", 1)[1].partition("?")
    options: dict[str, Any] = {}
    for key, value in parse_qsl(query, keep_blank_values=True):
        try:
            if key in _BUILTIN_INT:
                options[key] = int(value)
            elif key == "direct_only":
                options[key] = value.lower() in ("1", "true", "yes", "")
            elif key == "test_probes":
                options[key] = value
            else:
                raise LtraceError(f"{path}: unknown builtin option {key!r} "
                                  f"(use {', '.join(_BUILTIN_INT + ('direct_only', 'test_probes'))})")
        except ValueError:
            raise LtraceError(f"{path}: option {key} must be an integer, got {value!r}") from None
    return name, options


def _fingerprint(root: Path) -> str:
    """Digest of every file's relative path, size and mtime under root (a changed folder re-ingests)."""
    import hashlib

    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            st = p.stat()
            h.update(f"{p.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _subset(views: list[SourceView], n: int | None) -> list[SourceView]:
    """At most n views, evenly spaced over the split-ordered list (splits keep their proportions)."""
    if n is None or n >= len(views):
        return views
    order = sorted(views, key=lambda v: SPLITS.index(v.split))
    return [order[i] for i in evenly_spaced(len(order), n)]


def _thumb(img: np.ndarray) -> np.ndarray:
    """Block-mean thumbnail of (H,W,C) with its long side near SHEET_TILE."""
    n = max(1, max(img.shape[:2]) // SHEET_TILE)
    return block_mean(img, n)


def _contact_sheet(path: Path, tiles: list[tuple[str, np.ndarray]]) -> None:
    """Grid of (view RGB | mask) thumbnail pairs, linear in, sRGB PNG out."""
    h = max(t.shape[0] for _, t in tiles)
    w = max(t.shape[1] for _, t in tiles)
    cols = min(4, len(tiles))
    rows = -(-len(tiles) // cols)
    gap = 4
    sheet = np.full((rows * (h + gap) + gap, cols * (2 * w + 3 * gap) + gap, 3), 0.18, np.float32)
    for k, (_, t) in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = gap + r * (h + gap), gap + c * (2 * w + 3 * gap)
        sheet[y:y + t.shape[0], x:x + t.shape[1]] = t[..., :3]
        sheet[y:y + t.shape[0], x + w + gap:x + w + gap + t.shape[1]] = t[..., 3:4]
    images.write_png(path, sheet)


def _write_gt(out: Path, view: SourceView, cam: Camera, norm: Normalization, bg: np.ndarray,
              downscale: int) -> dict:
    """Write one view's ground-truth maps; returns its views.json ``gt`` record."""
    rec: dict[str, Any] = {}
    for kind in sorted(view.gt):
        m = load_gt(view, kind, cam, downscale)
        if kind == "depth":
            m = m * norm.scale
        rel = f"gt/{kind}/{view.name}.exr"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        exr.write_rgb_exr(out / rel, m if m.shape[-1] == 3 else m[..., 0], preview=False)
        look = {"normal": (m + 1.0) / 2.0, "depth": m / max(float(m.max()), 1e-12)}.get(kind, m)
        write_preview((out / rel).with_suffix(".png"), look)   # normals as (n+1)/2, depth / max
        rec[kind] = rel
    if view.relit:
        rec["relit"] = {}
        for probe, src in sorted(view.relit.items()):
            rel = f"gt/relit/{probe}/{view.name}.exr"
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            img = load_relit(src, cam, bg, downscale)
            exr.write_rgb_exr(out / rel, img, preview=False)
            write_preview((out / rel).with_suffix(".png"), img)
            rec["relit"][probe] = rel
    return rec


def _normalization(scene: SourceScene, cams: list[Camera], masks: list[np.ndarray]) -> Normalization:
    """The scene's normalization by the reader's method."""
    if scene.normalization == "gt_mesh":
        return Normalization.from_sphere(*mesh_sphere(meshes.load_mesh(scene.gt_mesh).vertices), "gt_mesh")
    if scene.normalization == "given":
        scale, center = scene.given_normalization  # type: ignore[misc]
        return Normalization(scale, center, "given")
    if scene.normalization == "camera_axes":
        return Normalization.from_sphere(axes_meeting_point(cams), scene.bound_radius, "camera_axes")  # type: ignore[arg-type]
    return Normalization.from_sphere(*visual_hull_sphere(cams, masks), "visual_hull")


def _progress() -> Progress:
    """A rich progress bar: description, bar, done/total, elapsed."""
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())


def run(ws: Workspace, params: dict) -> Artifact:
    """Ingest ``params['path']`` into a new dataset artifact of ``ws`` (or return the cached one).

    ``params['force']`` (not part of the cache key) reruns even when a current artifact matches.
    """
    params = dict(params)
    force = bool(params.pop("force", False))
    p = _params(params)
    root = _source_root(p["path"])
    scene = read_source(root, p["format"], seed=p["seed"])
    views = _subset(scene.views, p["max_views"])
    if "holdout" in p:
        _resplit(scene, views, p["holdout"], p["seed"])
    sources = {"folder": str(root.resolve()), "fingerprint": _fingerprint(root)}
    with ws.open_run("dataset", p, sources=sources, force=force) as run:
        if run.cached is not None:
            return run.cached
        out = run.dir
        _write_payload(out, scene, views, p, run.metrics, run.timer)
    assert run.artifact is not None
    return run.artifact


def _resplit(scene: SourceScene, views: list[SourceView], holdout: int, seed: int) -> None:
    """Give ``holdout`` of the kept ``views`` each to val and test (``common.seeded_split``, the
    same seed as the reader's split), the rest to train; only for formats without splits of their
    own. After ``--max-views``, so the counts hold for what is ingested."""
    if scene.split_source != "seeded":
        raise LtraceError(f"{HOLDOUT_FORMATS}; {scene.format} has its own")
    for v, split in zip(views, seeded_split(len(views), seed, holdout)):
        v.split = split


def _write_payload(out: Path, scene: SourceScene, views: list[SourceView], p: dict, metrics: dict,
                   timer: Callable[[str], AbstractContextManager[None]]) -> None:
    """Decode, normalize and write every payload file of the dataset artifact into ``out``:
    ``views``, the ones of ``scene`` that ``--max-views`` keeps."""
    ds = p["downscale"]
    bg = np.asarray(BACKGROUNDS[p["background"]], np.float32)
    cams = [v.camera.scaled(1.0 / ds) if ds > 1 else v.camera for v in views]
    for v, c in zip(views, cams):
        if c.width < 1 or c.height < 1:
            raise LtraceError(f"--downscale {ds} leaves no pixels of view {v.name}")
    (out / "images").mkdir()
    show = set(evenly_spaced(len(views), SHEET_VIEWS).tolist())

    keep_masks = scene.normalization == "visual_hull"

    def one(k: int) -> tuple[float, np.ndarray | None, np.ndarray | None]:
        rgba = load_view(views[k], views[k].camera, bg, ds)
        half = views[k].image.suffix.lower() in INTEGER_FORMATS
        exr.write_rgb_exr(out / "images" / f"{views[k].name}.exr", rgba, half=half, preview=False)
        write_preview(out / "images" / f"{views[k].name}.png", rgba[..., :3])   # composited: alpha adds nothing to look at
        mask = rgba[..., 3].astype(np.float16) if keep_masks else None   # half the memory of float32
        return float(rgba[..., 3].mean()), mask, (_thumb(rgba) if k in show else None)

    masks: list[np.ndarray] = []          # coverage (H,W), kept only for the visual hull
    coverage: list[float] = []
    tiles: list[tuple[str, np.ndarray]] = []
    with timer("images"), _progress() as bar, ThreadPoolExecutor(THREADS) as pool:
        task = bar.add_task(f"ingest {scene.format}: images", total=len(views))
        for k, (cov, mask, thumb) in enumerate(pool.map(one, range(len(views)))):
            coverage.append(cov)
            if mask is not None:
                masks.append(mask)
            if thumb is not None:
                tiles.append((views[k].name, thumb))
            bar.advance(task)
    with timer("normalize"):
        norm = _normalization(scene, cams, masks)
    ncams = [norm.camera(c) for c in cams]
    records = []
    gt_views = [k for k, v in enumerate(views) if v.gt or v.relit]
    gts: dict[int, dict] = {}
    if gt_views:
        with timer("ground_truth"), _progress() as bar, ThreadPoolExecutor(THREADS) as pool:
            task = bar.add_task("ingest: ground truth", total=len(gt_views))
            for k, rec in zip(gt_views, pool.map(lambda k: _write_gt(out, views[k], views[k].camera, norm, bg, ds), gt_views)):
                gts[k] = rec
                bar.advance(task)
    for k, (v, c) in enumerate(zip(views, ncams)):
        records.append({"name": v.name, "split": v.split, "camera": c.to_dict(),
                        "image": f"images/{v.name}.exr", "gt": gts.get(k, {})})
    (out / "views.json").write_text(json.dumps(records, indent=1) + "\n")
    (out / "normalization.json").write_text(json.dumps(norm.to_dict(), indent=2) + "\n")
    if scene.gt_mesh is not None:
        mesh = meshes.load_mesh(scene.gt_mesh)
        mesh.vertices = norm.points(mesh.vertices)
        (out / "gt").mkdir(exist_ok=True)
        meshes.save_mesh(out / "gt" / "mesh.ply", mesh)
    for src, name in ((scene.gt_light, "light.exr"), (scene.gt_probe, "probe.exr")):
        if src is not None:
            (out / "gt").mkdir(exist_ok=True)
            exr.write_rgb_exr(out / "gt" / name, exr.read_rgb_exr(src)[..., :3])
    if scene.gt_material is not None:
        (out / "gt").mkdir(exist_ok=True)
        shutil.copyfile(scene.gt_material, out / "gt" / "material.json")
    _contact_sheet(out / "contact_sheet.png", tiles)
    sizes = {(c.width, c.height) for c in ncams}
    metrics.update({
        "format": scene.format,
        "views": len(views),
        "views_in_source": len(scene.views),
        **{f"views_{s}": sum(v.split == s for v in views) for s in SPLITS},
        "split_source": scene.split_source,
        "width": ncams[0].width, "height": ncams[0].height, "uniform_size": len(sizes) == 1,
        "distorted": any(c.distortion is not None for c in ncams),
        "normalization": norm.method, "scale": norm.scale,
        "foreground_fraction": float(np.mean(coverage)),
        "has_gt_mesh": scene.gt_mesh is not None, "has_gt_light": scene.gt_light is not None,
        "has_gt_probe": scene.gt_probe is not None,
        "has_gt_material": scene.gt_material is not None,
        "gt_kinds": sorted({k for v in views for k in v.gt}),
        "relit_probes": sorted({k for v in views for k in v.relit}),
        "notes": scene.notes,
    })
