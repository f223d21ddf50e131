"""Stage ``fit-surface``: dataset artifact -> surface artifact (NeuS SDF + radiance field).

Payload: ``model.pt`` (field for downstream stages, ``ltcli.sdf.neural``), ``checkpoint.pt``
(full training state), ``config.json``, ``history.json``, ``curve.png``, ``val/step_*.png``
(RGB | target | sphere-traced normals | depth), ``test/<view>.exr`` + ``.png`` renders; with
``test_curve`` also ``test_curve.json``: the test scores of the model at each validation, by fit time.

Resume: training state lives in ``<workspace>/surface/.resume/<key>/`` (outside the atomic
temp folder, which a killed run loses) and is checkpointed every ``ckpt_every`` steps;
``resume=True`` continues from it bit for bit; a completed run removes it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch

from ltcli.cameras import Camera
from ltcli.dataset import Dataset, View
from ltcli.datasets.common import evenly_spaced
from ltcli.datasets.load import shrink_to
from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.io.images import write_png
from ltcli.metrics.image import image_metrics
from ltcli.neus.bounds import hull_occupancy_prior, hull_signed_distance, visual_hull_aabb
from ltcli.neus.config import PRESETS, TrainConfig, preset
from ltcli.neus.trainer import CHECKPOINT, SNAPSHOTS, Trainer
from ltcli.neus.views import RayBank, ViewRays, render_view
from ltcli.sdf.neural import MODEL_FILE, measure_lipschitz, save_surface_model
from ltcli.workspace import Artifact, Workspace, digest

DEFAULTS = {"preset": "fast", "iters": None, "batch_rays": None, "seed": 0, "val_every": None,
            "test_views": 8, "test_curve": False, "device": "auto", "overrides": {}}


def _params(params: dict) -> dict:
    bad = set(params) - set(DEFAULTS)
    if bad:
        raise LtraceError(f"fit-surface: unknown parameters {sorted(bad)}")
    p = {**DEFAULTS, **params}
    if p["preset"] not in PRESETS:
        raise LtraceError(f"unknown preset '{p['preset']}' (choose from {', '.join(PRESETS)})")
    for k in ("iters", "batch_rays", "val_every"):
        if p[k] is not None and int(p[k]) < (0 if k == "val_every" else 1):
            raise LtraceError(f"--{k.replace('_', '-')} must be positive, got {p[k]}")
    if int(p["test_views"]) < 0:
        raise LtraceError(f"test_views must be >= 0, got {p['test_views']}")
    if not isinstance(p["test_curve"], bool):
        raise LtraceError(f"test_curve must be true or false, got {p['test_curve']!r}")
    return p


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise LtraceError("--device cuda asked for, but no CUDA device is available")
    return torch.device(name)


def shrunk_view_rays(name: str, cam: Camera, rgba: np.ndarray, max_side: int | None = None) -> ViewRays:
    """The rays of an (H, W, 4) linear RGBA view, shrunk by an integer block mean (and ``cam`` with
    it) until its longer side is at most ``max_side`` (None: full size)."""
    rgba, cam = shrink_to(rgba, cam, max_side)
    return ViewRays.from_camera(name, cam, rgba[..., :3], rgba[..., 3])


def _view_rays(view: View, max_side: int | None = None) -> ViewRays:
    return shrunk_view_rays(view.name, view.camera, np.concatenate([view.rgb(), view.alpha()[..., None]], -1), max_side)


def _composited(views: list[ViewRays], bg: np.ndarray) -> bool:
    """True when pixels outside the masks already show the background (synthetic data). Renders
    are then scored on whole images, else (DTU's photos keep their backdrop) inside the masks,
    whatever pixels the color loss covers."""
    for v in views:
        out = v.alpha.numpy() < 1e-3
        if out.any() and np.abs(v.rgb.numpy()[out] - bg).max() > 2e-3:
            return False
    return True


def build_config(p: dict, train: list[ViewRays], cams, composited: bool) -> TrainConfig:
    """The preset with the command's overrides, the color-loss mode and the grid box set. The
    color loss covers every pixel when the images show the background outside their masks
    (``composited``: :func:`_composited`) and only the masked pixels otherwise (DTU's photos keep
    their backdrop), unless the overrides name ``color_loss_on``."""
    cfg = preset(p["preset"])
    if p["iters"] is not None:
        cfg.iters = int(p["iters"])
    if p["batch_rays"] is not None:
        cfg.batch_rays = int(p["batch_rays"])
    if p["val_every"] is not None:
        cfg.val_every = int(p["val_every"])
    cfg.seed = int(p["seed"])
    d = cfg.to_dict()
    for key, val in p["overrides"].items():          # "field.sdf_resolutions": [..], "lr": ..
        *path, leaf = key.split(".")
        node = d
        for k in path:
            node = node.get(k) if isinstance(node, dict) else None
            if node is None:
                break
        if not isinstance(node, dict) or leaf not in node:
            raise LtraceError(f"fit-surface: unknown override '{key}'")
        node[leaf] = val
    cfg = TrainConfig.from_dict(d)
    if "color_loss_on" not in p["overrides"]:
        cfg.color_loss_on = "all" if composited else "mask"
    if cfg.field.kind == "grid" and "field.aabb" not in p["overrides"]:
        cfg.field.aabb = visual_hull_aabb(cams, [v.alpha.numpy() for v in train])
    return cfg


def _set_hull_prior(trainer: Trainer, cams, train: list[ViewRays]) -> bool:
    """Start a grid field with a prior grid at the visual hull of the training masks (the sphere
    when the masks carve nothing); returns whether the hull was used."""
    field = trainer.model.field
    if getattr(field, "prior_resolution", 0) <= 0:
        return False
    nodes = field.prior_nodes().cpu().numpy().astype(np.float64)
    sdf = hull_signed_distance(cams, [v.alpha.numpy() for v in train], nodes, field.prior_resolution)
    if sdf is None:
        return False
    field.set_prior(torch.from_numpy(sdf))
    return True


HULL_PRIOR_METHOD = "silhouette-cones"     # hull_signed_distance's method (until session 37: a distance transform)


def _sources(p: dict) -> dict:
    """What the run depends on outside the workspace: the preset's definition and the hull
    prior's method (code), so a fit made before either changed is not a cache hit."""
    return {"preset": digest(preset(p["preset"]).to_dict()), "hull_prior": HULL_PRIOR_METHOD}


def _resume_dir(ws: Workspace, p: dict, dataset: Artifact) -> Path:
    return ws.root / "surface" / ".resume" / digest([p, dataset.digest, _sources(p)])


def _test_metrics(trainer: Trainer, views: list[ViewRays], masked: bool, out: Path | None) -> list[dict]:
    """PSNR/SSIM (sRGB) of each test view rendered at full size; with ``out`` also its EXR + PNG
    render under ``out/test``."""
    per = []
    for v in views:
        r = render_view(trainer.model, v, trainer.background, trainer.cfg.render, hits=False)
        if out is not None:
            exr.write_rgb_exr(out / "test" / f"{v.name}.exr", r["color"].astype(np.float32))
            write_png(out / "test" / f"{v.name}.png", r["color"])
        per.append({"view": v.name, **image_metrics(r["color"], v.rgb.numpy(), v.alpha.numpy() if masked else None)})
    return per


def _mean_scores(per: list[dict]) -> dict:
    if not per:
        return {"test_psnr": None, "test_ssim": None, "test_views": 0}
    return {"test_psnr": float(np.mean([m["psnr"] for m in per])),
            "test_ssim": float(np.mean([m["ssim"] for m in per])), "test_views": len(per)}


def _evaluate(trainer: Trainer, views: list[ViewRays], out: Path, masked: bool) -> dict:
    """Render test views at full size, write EXR + PNG, return mean PSNR/SSIM (sRGB)."""
    (out / "test").mkdir(parents=True, exist_ok=True)
    per = _test_metrics(trainer, views, masked, out)
    if per:
        (out / "test" / "metrics.json").write_text(json.dumps(per, indent=1))
    return _mean_scores(per)


def _test_curve(trainer: Trainer, views: list[ViewRays], masked: bool, snapshots: Path) -> list[dict]:
    """Mean test PSNR/SSIM of each model state saved at a validation (``Trainer(snapshots=True)``),
    with its step and fit times, in step order. Loads each state into ``trainer.model``."""
    curve = []
    for f in sorted(snapshots.glob("step_*.pt")):
        snap = torch.load(f, map_location=trainer.device, weights_only=False)
        trainer.model.load_state_dict(snap["model"])
        curve.append({"step": int(snap["step"]), "wall_s": float(snap["wall_s"]), "cpu_s": float(snap["cpu_s"]),
                      **_mean_scores(_test_metrics(trainer, views, masked, None))})
    return curve


def run(ws: Workspace, params: dict) -> Artifact:
    """Fit the surface of the workspace's dataset (``params``: see ``DEFAULTS``; plus the
    non-key options ``from`` (dataset spec), ``force``, ``resume``, ``progress`` and
    ``stop_after`` (pause after that many steps, leaving a resumable state: raises LtraceError))."""
    params = dict(params)
    force, resume = bool(params.pop("force", False)), bool(params.pop("resume", False))
    progress, stop_after = bool(params.pop("progress", True)), params.pop("stop_after", None)
    spec = params.pop("from", None)
    p = _params(params)
    dataset = ws.resolve_input("dataset", spec)
    ds = Dataset(dataset)
    train_v = ds.split("train")
    if not train_v:
        raise LtraceError(f"{dataset.ref} has no train views")
    val_v = (ds.split("val") or ds.split("test"))[:1]
    test_all = ds.split("test")
    test_v = [test_all[i] for i in evenly_spaced(len(test_all), int(p["test_views"]))]
    device = _device(p["device"])
    bg = ds.background
    with ws.open_run("surface", p, inputs={"dataset": dataset}, sources=_sources(p), force=force) as run:
        if run.cached is not None:
            return run.cached
        with run.timer("load"):
            train = [_view_rays(v) for v in train_v]
        composited = _composited(train, bg)
        cfg = build_config(p, train, [v.camera for v in train_v], composited)
        val = [_view_rays(v, cfg.val_max_side) for v in val_v]
        state_dir = _resume_dir(ws, p, dataset)
        if not resume and state_dir.exists():
            shutil.rmtree(state_dir)
        prior = None
        if cfg.render.occupancy_res > 0:
            prior = torch.from_numpy(hull_occupancy_prior([v.camera for v in train_v], [v.alpha.numpy() for v in train],
                                                          cfg.field.aabb, cfg.render.occupancy_res))
        trainer = Trainer(cfg, RayBank.from_views(train), val, torch.from_numpy(bg), state_dir,
                          device=device, progress=progress, occupancy_prior=prior,
                          snapshots=bool(p["test_curve"]) and bool(test_v), score_masked=not composited)
        hull = _set_hull_prior(trainer, [v.camera for v in train_v], train)
        if resume and (state_dir / CHECKPOINT).exists():
            trainer.load_checkpoint(state_dir / CHECKPOINT)
        del train
        with run.timer("train"):
            result = trainer.train(max_steps=None if stop_after is None else int(stop_after))
        if not result.finished:
            raise LtraceError(f"fit-surface paused after step {result.step} of {cfg.iters}; "
                              "continue with 'ltrace fit-surface --resume'")
        out = run.dir
        lo, hi = (torch.tensor(c, dtype=torch.float32, device=device) for c in cfg.field.aabb)
        lip = measure_lipschitz(trainer.model.field, lo, hi, res=24)
        save_surface_model(out / MODEL_FILE, cfg.field, trainer.model.field, float(trainer.model.inv_s().detach()), lip)
        shutil.copy2(state_dir / CHECKPOINT, out / CHECKPOINT)
        for name in ("curve.png", "val"):
            src = state_dir / name
            if src.is_dir():
                shutil.copytree(src, out / name)
            elif src.exists():
                shutil.copy2(src, out / name)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
        (out / "history.json").write_text(json.dumps(trainer.history))
        test = [_view_rays(v) for v in test_v]
        with run.timer("evaluate"):
            run.metrics.update(_evaluate(trainer, test, out, not composited))
        run.metrics.update({"iters": result.step, "wall_s": result.wall_s, "cpu_s": result.cpu_s, "early_stopped": result.early_stopped,
                            "best_val_psnr": result.best_val_psnr if np.isfinite(result.best_val_psnr) else None,
                            "inv_s": float(trainer.model.inv_s().detach()), "lipschitz": lip,
                            "field": cfg.field.kind, "hull_prior": hull, "color_loss_on": cfg.color_loss_on,
                            "scored_on": "all" if composited else "mask",
                            "aabb": [list(cfg.field.aabb[0]), list(cfg.field.aabb[1])],
                            "train_rays": len(trainer.train_rays), "device": str(device),
                            "s_per_iter": result.wall_s / max(result.step, 1)})
        if trainer.snapshots:                  # last: it loads the earlier states into the model
            with run.timer("test_curve"):
                curve = _test_curve(trainer, test, not composited, state_dir / SNAPSHOTS)
            (out / "test_curve.json").write_text(json.dumps(curve, indent=1))
            run.metrics["test_curve"] = curve
    shutil.rmtree(state_dir, ignore_errors=True)
    assert run.artifact is not None
    return run.artifact
