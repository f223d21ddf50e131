"""``ltrace factorize``: dataset + visibility artifacts -> a ``factors`` artifact.

Inputs: the dataset artifact (images, cameras, ground truth) and a visibility artifact with
per-view maps (``ltcli.factorize.inputs``); train views are fitted, val views (when the
visibility artifact has them) validate (``--brdf auto``) and are scored. Without val maps, a
fixed 5 % of the train samples validates and scores re-rendering. With ``visibility_online``
(``ltrace`` | ``volume``) every training batch's visibility is recomputed from the SDF the
visibility artifact traced, with its L-Tracing knobs (``online_visibility``; the paper's stage
2), instead of read from the maps; outputs and metrics still use the maps.

Payload: ``checkpoint.pt`` (``ltcli.factorize.checkpoint``), ``light.exr`` (learned light,
lat-long H x W RGB linear) + ``light.png`` (scaled by 1 / its 99th percentile, so the preview
shows structure; the EXR is unscaled), ``views/<view>/{albedo,rgb}.exr`` and, by model,
``roughness.exr`` + ``specular.exr`` (ggx) or ``latent.exr`` (latent: channels R, G, B = z),
each with a PNG preview, ``training_curve.png``.
Metrics: brdf_model, wall_s, s_per_iter, samples_train, samples_val, light_grid, rerender_psnr
(foreground, val views or held-out samples), and where ground truth exists albedo_psnr_raw /
albedo_psnr_aligned (per-channel least squares over all val views, ``ltcli.metrics.image``) and
light_corr (``ltcli.factorize.evaluate.light_correlation`` over the supported texels);
visibility_online, online_vis_s and online_vis_s_per_iter (seconds tracing batches).
Param ``light_init`` (intrinsic | constant; None: intrinsic for lambert, constant for ggx /
latent, ``ltcli.factorize.train``) is stored, so factors made before it existed are no cache hits.
"""

from __future__ import annotations

import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import torch
import trimesh
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.factorize.checkpoint import CHECKPOINT_NAME, save_factors
from ltcli.factorize.evaluate import ground_truth_albedo, ground_truth_light, light_correlation, light_support
from ltcli.factorize.inputs import ViewMaps, concat, light_grid_of, load_view, visibility_views
from ltcli.factorize.models import BRDF_KINDS
from ltcli.factorize.online import ONLINE_METHODS, OnlineVisibility
from ltcli.factorize.samples import SurfaceSamples
from ltcli.factorize.select import select_model
from ltcli.factorize.train import LIGHT_INITS, LOSS_WEIGHTS, PRESETS, FactorizeConfig, Factorizer, fit, predict
from ltcli.io import exr
from ltcli.io.images import write_png
from ltcli.lights import LightGrid
from ltcli.metrics.image import psnr, raw_and_aligned
from ltcli.reflectance.prior import SHIPPED_DIR, BRDFPrior
from ltcli.sdf.base import SDF
from ltcli.sdf.grid import GridSDF
from ltcli.sdf.mesh_sdf import GT_GRID_BOUND, mesh_to_grid
from ltcli.tracing.ltrace import BACKENDS
from ltcli.tracing.params import LTraceParams
from ltcli.workspace import Artifact, Workspace, digest

DEFAULTS: dict[str, Any] = {"brdf": "ggx", "preset": "fast", "iters": None, "rays": None, "weights": "paper",
                            "albedo_smooth": None, "brdf_smooth": None, "jitter": None, "prior": None,
                            "visibility_online": None, "online_backend": "auto", "light_init": None, "seed": 0, "device": None,
                            "from": None, "dataset": None}
VAL_FRACTION = 0.05


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"factorize: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **{k: v for k, v in params.items() if v is not None}}
    if p["brdf"] not in (*BRDF_KINDS, "auto"):
        raise LtraceError(f"--brdf must be one of {', '.join((*BRDF_KINDS, 'auto'))}; got {p['brdf']!r}")
    if p["preset"] not in PRESETS:
        raise LtraceError(f"--preset must be one of {', '.join(PRESETS)}; got {p['preset']!r}")
    if p["visibility_online"] not in (None, *ONLINE_METHODS):
        raise LtraceError(f"--visibility-online must be one of {', '.join(ONLINE_METHODS)}; got {p['visibility_online']!r}")
    if p["online_backend"] not in BACKENDS:
        raise LtraceError(f"--online-backend must be one of {', '.join(BACKENDS)}; got {p['online_backend']!r}")
    if p["light_init"] not in (None, *LIGHT_INITS):
        raise LtraceError(f"light_init must be one of {', '.join(LIGHT_INITS)}; got {p['light_init']!r}")
    if p["weights"] not in LOSS_WEIGHTS:
        raise LtraceError(f"--weights must be one of {', '.join(LOSS_WEIGHTS)}; got {p['weights']!r}")
    for k in ("iters", "rays"):
        if p[k] is not None and int(p[k]) < 1:
            raise LtraceError(f"--{k} must be positive, got {p[k]}")
    for k in ("albedo_smooth", "brdf_smooth", "jitter"):
        if p[k] is not None and float(p[k]) < 0:
            raise LtraceError(f"--{k.replace('_', '-')} must be >= 0, got {p[k]}")
    if p["device"] is None:
        p["device"] = "cuda" if torch.cuda.is_available() else "cpu"
    if p["prior"] is not None:
        p["prior"] = str(Path(p["prior"]).expanduser().resolve())
    return p


def _config(p: dict) -> FactorizeConfig:
    return FactorizeConfig.from_preset(p["preset"], brdf=p["brdf"] if p["brdf"] != "auto" else "lambert",
                                       iters=p["iters"], rays=p["rays"], weights=p["weights"],
                                       albedo_smooth=p["albedo_smooth"], brdf_smooth=p["brdf_smooth"],
                                       jitter_std=p["jitter"], light_init=p["light_init"], seed=p["seed"],
                                       device=p["device"])


def _load_samples(ds: Dataset, vis_dir: Path) -> tuple[SurfaceSamples, SurfaceSamples | None, list[ViewMaps], object]:
    names = visibility_views(vis_dir)
    if not names:
        raise LtraceError(f"{vis_dir} has no per-view maps (views/<view>/geometry.exr + vis.exr)")
    grid = light_grid_of(vis_dir, names[0])
    train, val, maps = [], [], []
    with _bar() as bar:
        task = bar.add_task("read views", total=len(names), info="")
        for i, name in enumerate(names):
            s, m = load_view(ds, vis_dir, name, grid, i)
            (train if m.view.split == "train" else val).append(s)
            maps.append(m)
            bar.advance(task)
    if not train:
        raise LtraceError(f"{vis_dir} has no maps of train views; nothing to fit")
    tr = concat(train, names)
    va = concat(val, names) if val else None
    if len(tr) == 0:
        raise LtraceError("no train pixel both hits the surface and is foreground")
    return tr, va, maps, grid


def _bar() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("{task.fields[info]}"))


def _split_holdout(train: SurfaceSamples, seed: int) -> tuple[SurfaceSamples, SurfaceSamples]:
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(train), generator=g)
    k = max(1, int(VAL_FRACTION * len(train)))
    return train.subset(perm[k:]), train.subset(perm[:k])


def _image(values: torch.Tensor, samples: SurfaceSamples, view: int, m: ViewMaps, fill: np.ndarray) -> np.ndarray:
    sel = samples.view == view
    img = np.broadcast_to(fill.astype(np.float32), (*m.mask.shape, values.shape[1])).copy().reshape(-1, values.shape[1])
    img[samples.pixel[sel].numpy()] = values[sel].numpy()
    return img.reshape(*m.mask.shape, values.shape[1])


def _curve(path: Path, history: dict[str, list[float]]) -> None:
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.semilogy(history["loss"], lw=0.7, label="total loss")
    ax.semilogy(history["rgb"], lw=0.7, label="sRGB MSE")
    ax.set_xlabel("iteration")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _write_outputs(out: Path, model: Factorizer, samples: SurfaceSamples, maps: list[ViewMaps],
                   ds: Dataset, device: str) -> dict[str, torch.Tensor]:
    """Write the light and every view's maps; returns the predictions for ``samples``."""
    pred = predict(model, samples, device=device)
    light = model.light().detach().cpu().numpy().reshape(model.grid.h, model.grid.w, 3)
    exr.write_rgb_exr(out / "light.exr", light, preview=False)
    scale = float(np.percentile(light, 99)) or 1.0
    write_png(out / "light.png", np.clip(light / scale, 0, 1))
    bg = np.asarray(ds.background, np.float32)
    for vi, m in enumerate(maps):
        d = out / "views" / m.view.name
        d.mkdir(parents=True, exist_ok=True)
        exr.write_rgb_exr(d / "albedo.exr", _image(pred["albedo"], samples, vi, m, np.zeros(3)))
        exr.write_rgb_exr(d / "rgb.exr", _image(pred["rgb"], samples, vi, m, bg))
        par = pred["params"]
        if model.kind == "ggx":
            exr.write_rgb_exr(d / "roughness.exr", np.repeat(_image(par[:, :1], samples, vi, m, np.zeros(1)), 3, -1))
            exr.write_rgb_exr(d / "specular.exr", np.repeat(_image(par[:, 1:2], samples, vi, m, np.zeros(1)), 3, -1))
        elif model.kind == "latent":
            exr.write_rgb_exr(d / "latent.exr", _image(par, samples, vi, m, np.zeros(par.shape[1])))
    return pred


def _online_sdf(ws: Workspace, ds: Dataset, vis_art: Artifact, inputs: dict[str, Artifact], device: str) -> SDF:
    """The SDF the visibility artifact traced (its ``sdf`` param): the ground-truth mesh baked
    into the same exact-SDF grid, the fitted surface, or the mesh artifact's grid (added to
    ``inputs``)."""
    vp = vis_art.params
    if vp["sdf"] == "gt-mesh":
        if ds.gt_mesh_path is None:
            raise LtraceError(f"{vis_art.ref} traced the ground-truth mesh, but {ds.artifact.ref} has none")
        return mesh_to_grid(trimesh.load(ds.gt_mesh_path, force="mesh"), res=int(vp["grid_res"]), bound=GT_GRID_BOUND)
    if vp["sdf"] == "surface":
        from ltcli.sdf.neural import load_surface_sdf

        inputs["surface"] = ws.resolve_input("surface")
        return load_surface_sdf(inputs["surface"].path, device=device)
    inputs["mesh"] = ws.resolve_input("mesh")
    return GridSDF.load(inputs["mesh"].path)


def online_visibility(ws: Workspace, ds: Dataset, vis_art: Artifact, method: str, grid: LightGrid,
                      inputs: dict[str, Artifact], device: str = "cpu", backend: str = "auto") -> OnlineVisibility:
    """Per-batch visibility with the visibility artifact's SDF and L-Tracing knobs."""
    lt = LTraceParams(**{f.name: vis_art.params[f.name] for f in fields(LTraceParams) if f.name in vis_art.params})
    return OnlineVisibility(method, _online_sdf(ws, ds, vis_art, inputs, device), grid, lt, device, backend)


def run(ws: Workspace, params: dict) -> Artifact:
    """Factorize the newest current visibility artifact (or ``params['from']``); ``params['force']``
    reruns even when a current artifact with the same parameters exists."""
    params = dict(params)
    force = bool(params.pop("force", False))
    p = _params(params)
    vis_art = ws.resolve_input("visibility", p["from"])
    ds_art = ws.resolve_input("dataset", p["dataset"])
    ds = Dataset(ds_art)
    stored = {k: v for k, v in p.items() if k not in ("from", "dataset")}
    inputs = {"dataset": ds_art, "visibility": vis_art}
    online = None
    if p["visibility_online"] is not None:
        grid0 = light_grid_of(vis_art.path, visibility_views(vis_art.path)[0])
        online = online_visibility(ws, ds, vis_art, p["visibility_online"], grid0, inputs, p["device"],
                                   p["online_backend"])
    # the resolved config (preset + defaults + params) is a source: factors made before a preset
    # or a default changed are not reused for it
    sources = {"config": digest(_config(p).to_dict())}
    with ws.open_run("factors", stored, inputs=inputs, sources=sources, force=force) as run:
        if run.cached is not None:
            return run.cached
        t0 = time.perf_counter()
        train, val, maps, grid = _load_samples(ds, vis_art.path)
        fit_set, holdout = (train, val) if val is not None else _split_holdout(train, p["seed"])
        cfg = _config(p)
        prior = None
        if p["brdf"] in ("latent", "auto"):
            prior = BRDFPrior.load(Path(p["prior"]) if p["prior"] else SHIPPED_DIR)
        with _bar() as bar:
            def on_fit(kind: str):
                task = bar.add_task(f"factorize ({kind})", total=cfg.iters, info="")

                def tick(step: int, losses: dict[str, float]) -> None:
                    bar.update(task, completed=step + 1, info=f"sRGB MSE {losses['rgb']:.2e}")
                return tick

            with run.timer("fit"):
                if p["brdf"] == "auto":
                    res, report = select_model(fit_set, holdout, grid, cfg, prior, on_fit=on_fit, online=online)
                    run.metrics["auto"] = report
                else:
                    res = fit(fit_set, grid, cfg, prior, progress=on_fit(cfg.brdf), online=online)
        model = res.model
        save_factors(run.dir / CHECKPOINT_NAME, model, cfg)
        _curve(run.dir / "training_curve.png", res.history)
        with run.timer("write"):
            everything = concat([train] + ([val] if val is not None else []), train.view_names)
            pred = _write_outputs(run.dir, model, everything, maps, ds, cfg.device)
        run.metrics.update(_metrics(model, everything, pred, holdout, maps, ds, grid, cfg.device))
        run.metrics.update({"brdf_model": model.kind, "s_per_iter": res.s_per_iter,
                            "samples_train": len(fit_set), "samples_val": len(holdout),
                            "light_grid": f"{grid.h}x{grid.w}", "wall_s": time.perf_counter() - t0,
                            "visibility_online": p["visibility_online"]})
        if online is not None:
            run.metrics.update({"online_vis_s": online.seconds,
                                "online_vis_s_per_iter": online.seconds / max(online.calls, 1)})
    return run.artifact


def _metrics(model: Factorizer, everything: SurfaceSamples, pred: dict[str, torch.Tensor], holdout: SurfaceSamples,
             maps: list[ViewMaps], ds: Dataset, grid, device: str) -> dict:
    out: dict[str, Any] = {}
    hold = predict(model, holdout, device=device)
    out["rerender_psnr"] = psnr(hold["rgb"][:, None].numpy(), holdout.rgb[:, None].numpy())
    val_views = [i for i, m in enumerate(maps) if m.view.split != "train"]
    preds, gts, masks = [], [], []
    for vi in val_views:
        gt = ground_truth_albedo(maps[vi])
        if gt is None:
            continue
        preds.append(_image(pred["albedo"], everything, vi, maps[vi], np.zeros(3)))
        gts.append(gt)
        masks.append(maps[vi].alpha)
    if preds:
        r = raw_and_aligned(preds, gts, masks)
        out.update({"albedo_psnr_raw": r["raw"]["psnr"], "albedo_psnr_aligned": r["aligned"]["psnr"],
                    "albedo_scale": r["scale"]})
    gt_light = ground_truth_light(ds, grid)
    if gt_light is not None:
        out["light_corr"] = light_correlation(model.light().detach().cpu(), gt_light, light_support(everything, grid))
    return out

