"""NeuS training loop: seeded, deterministic on CPU, atomically checkpointed, resumable bit for bit.

Every random draw (ray batch, sample perturbation, eikonal points) comes from one
``torch.Generator`` whose state is saved in the checkpoint with the model, the optimizer, the
step and the history, so a run stopped after k steps and resumed ends with the same parameters
as one uninterrupted run (same device, same thread count).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ltcli.errors import LtraceError
from ltcli.factorize.losses import linear_to_srgb_t
from ltcli.fields import build_field
from ltcli.neus.config import TrainConfig
from ltcli.neus.model import NeuSModel
from ltcli.neus.occupancy import OccupancyGrid
from ltcli.neus.optim import MOMENT_GUARD_EVERY, RowAdam, zero_vanishing_moments
from ltcli.neus.regularizers import camera_centres, hidden_area, normal_smoothness, projected_points, surface_points
from ltcli.neus.renderer import render_rays
from ltcli.neus.sampling import near_far_box
from ltcli.metrics.image import psnr
from ltcli.neus.report import save_curve_png, save_validation_png
from ltcli.neus.schedule import LR_DECAYS, cos_anneal_ratio, lr_factor, sharpness_floor, smoothness_factor
from ltcli.neus.views import RayBank, ViewRays, render_view

CHECKPOINT = "checkpoint.pt"
SNAPSHOTS = "snapshots"          # model states at the validations (Trainer(snapshots=True))


@dataclass
class TrainResult:
    """What a call to :meth:`Trainer.train` ended with."""

    step: int
    finished: bool          # reached cfg.iters or stopped early (not merely paused)
    early_stopped: bool
    best_val_psnr: float
    wall_s: float
    cpu_s: float            # process CPU seconds (all threads): robust to other load on the machine


def color_error_loss(err: torch.Tensor, weight: torch.Tensor | None, norm: str) -> torch.Tensor:
    """The color loss of the absolute errors ``err`` (R, 3) of R rays, averaged over the rays with
    the weights ``weight`` (R,) (e.g. the mask; every ray alike when None).

    ``"l1"``: the mean error. ``"l2"``: the mean squared error (what PSNR scores) divided by twice
    the mean error, detached. The division makes its gradient with respect to each error, which is
    proportional to that error, average to the L1's constant one, so the regularizers' weights keep
    their balance against the color term; its value is about half the mean error."""
    if weight is None:
        mean = torch.mean
    else:
        den = 3.0 * weight.sum() + 1e-5
        mean = lambda t: (t * weight[:, None]).sum() / den                      # noqa: E731
    l1 = mean(err)
    return l1 if norm == "l1" else mean(err.square()) / (2.0 * l1.detach().clamp_min(1e-8))


def mask_loss(weight_sum: torch.Tensor, alpha: torch.Tensor, opaque: float) -> torch.Tensor:
    """Binary cross-entropy of the rendered opacities ``weight_sum`` (R,) against the mask values
    ``alpha`` (R,), with the opacities clamped to [1e-3, ``opaque``]: a ray at least ``opaque``
    opaque counts as fully covered and pulls on nothing. NeuS lets ``sigmoid(-s h)`` of the light
    through a solid whose SDF falls to ``-h`` along the ray, so a mask loss demanding more opacity
    thickens thin parts until ``s h`` reaches ``ln(opaque / (1 - opaque))`` (6.9 at 0.999)."""
    return F.binary_cross_entropy(weight_sum.clamp(1e-3, opaque), alpha.clamp(0, 1))


MAX_MASK_OPAQUE = 0.9999       # mask_opaque_level's cap (the cross-entropy stays finite)


def mask_opaque_level(inv_s: float, half_thickness: float) -> float:
    """The opacity ``sigmoid(s h)`` (capped at ``MAX_MASK_OPAQUE``) that NeuS gives a ray whose SDF
    falls to ``-h`` (``h = half_thickness``, world units) at sharpness ``s = inv_s``: as the
    :func:`mask_loss` level, the mask term stops thickening a solid at half thickness ``h``
    whatever ``s`` the fit has learned (a fixed level stops it at ``h = ln(opaque / (1 - opaque)) / s``)."""
    return min(1.0 / (1.0 + math.exp(-inv_s * half_thickness)), MAX_MASK_OPAQUE)


def _atomic_torch_save(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Trainer:
    """Trains a :class:`NeuSModel` on a :class:`RayBank`; writes into ``out_dir``:
    ``checkpoint.pt``, ``val/step_NNNNNN.png``, ``curve.png``."""

    def __init__(self, cfg: TrainConfig, train: RayBank, val_views: list[ViewRays], background: torch.Tensor,
                 out_dir: Path, *, device: torch.device | str = "cpu", progress: bool = True,
                 occupancy_prior: torch.Tensor | None = None, snapshots: bool = False,
                 score_masked: bool = False) -> None:
        """``occupancy_prior``: (R^3,) bool cells that may hold surface (e.g. the visual hull) of
        the occupancy grid, R = ``cfg.render.occupancy_res`` (all cells when None). ``snapshots``:
        at every validation also save the model's state, with the step and the times, to
        ``out_dir/snapshots/step_<step>.pt`` (:data:`SNAPSHOTS`), to score test views by time
        after the fit. ``score_masked``: the validation PSNR counts the pixels inside the views'
        masks only (photos whose backdrop the model does not render), not the whole image."""
        if len(train) == 0:
            raise LtraceError("no training rays (the dataset has no train views?)")
        if cfg.color_loss_on not in ("all", "mask"):
            raise LtraceError(f"color_loss_on must be 'all' or 'mask', got '{cfg.color_loss_on}'")
        if not cfg.color_background_weight >= 0:
            raise LtraceError(f"color_background_weight must be >= 0, got {cfg.color_background_weight}")
        if cfg.loss_space not in ("linear", "srgb"):
            raise LtraceError(f"loss_space must be 'linear' or 'srgb', got '{cfg.loss_space}'")
        if cfg.color_norm not in ("l1", "l2"):
            raise LtraceError(f"color_norm must be 'l1' or 'l2', got '{cfg.color_norm}'")
        if not 0.0 < cfg.smooth_final_ratio <= 1.0:
            raise LtraceError(f"smooth_final_ratio must be in (0, 1], got {cfg.smooth_final_ratio}")
        if cfg.normal_smooth_norm not in ("l1", "l2"):
            raise LtraceError(f"normal_smooth_norm must be 'l1' or 'l2', got '{cfg.normal_smooth_norm}'")
        if cfg.normal_smooth_band < 0:
            raise LtraceError(f"normal_smooth_band must be >= 0, got {cfg.normal_smooth_band}")
        if cfg.sharpness_final != 0 and not cfg.sharpness_final >= math.exp(10.0 * cfg.init_variance):
            raise LtraceError(f"sharpness_final must be 0 (off) or at least the initial s "
                              f"(exp(10 init_variance) = {math.exp(10.0 * cfg.init_variance):.4g}), "
                              f"got {cfg.sharpness_final}")
        if cfg.smooth_order not in (1, 2):
            raise LtraceError(f"smooth_order must be 1 or 2, got {cfg.smooth_order}")
        if cfg.hidden_area_weight < 0:
            raise LtraceError(f"hidden_area_weight must be >= 0, got {cfg.hidden_area_weight}")
        if cfg.hidden_area_weight > 0 and cfg.eikonal_random_points <= 0:
            raise LtraceError("hidden_area_weight > 0 needs eikonal_random_points > 0 (its sample points)")
        if not cfg.hidden_area_width > 0:
            raise LtraceError(f"hidden_area_width must be > 0, got {cfg.hidden_area_width}")
        if cfg.hidden_area_inner_width < 0:
            raise LtraceError(f"hidden_area_inner_width must be >= 0, got {cfg.hidden_area_inner_width}")
        if not 0.0 <= cfg.hidden_area_grazing_deg < 90.0:
            raise LtraceError(f"hidden_area_grazing_deg must be in [0, 90), got {cfg.hidden_area_grazing_deg}")
        if cfg.mask_half_thickness < 0:
            raise LtraceError(f"mask_half_thickness must be >= 0, got {cfg.mask_half_thickness}")
        if not 0.5 < cfg.mask_opaque < 1.0:
            raise LtraceError(f"mask_opaque must be in (0.5, 1), got {cfg.mask_opaque}")
        if cfg.lr_decay not in LR_DECAYS:
            raise LtraceError(f"lr_decay must be one of {', '.join(LR_DECAYS)}, got '{cfg.lr_decay}'")
        self.cfg = cfg
        self.device = torch.device(device)
        self.train_rays = RayBank(*(t.to(self.device) for t in (train.origins, train.dirs, train.rgb, train.alpha)))
        self.val_views = val_views
        self.background = background.to(self.device, torch.float32)
        self.out_dir = Path(out_dir)
        self.progress = progress
        self.snapshots = snapshots
        self.score_masked = score_masked
        torch.manual_seed(cfg.seed)
        field = build_field(cfg.field)
        occ = (OccupancyGrid(torch.tensor(cfg.field.aabb), cfg.render.occupancy_res, occupancy_prior)
               if cfg.render.occupancy_res > 0 else None)
        self.model = NeuSModel(field, cfg.init_variance, occ).to(self.device)
        self.optims = self._optimizers()
        self.ray_pool = self._informative_rays()
        self.camera_centres = camera_centres(self.train_rays.origins) if cfg.hidden_area_weight > 0 else None
        self.gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.step = 0
        self._set_sharpness_floor()
        self.history: list[dict] = []
        self.best_val = -math.inf
        self.stale = 0
        self.early_stopped = False
        self.growth_val: float | None = None      # validation PSNR when the last finer level was activated
        self.growth_step = 0                      # ... and the step it was activated at
        self.wall_s = 0.0
        self.cpu_s = 0.0

    def _informative_rays(self) -> torch.Tensor | None:
        """Indices (K,) of the training rays that cross the field's surface box when the sampler
        keeps to the box (``render.sample_in_box`` or occupancy marching): the others render the
        background whatever the field holds, so they teach it nothing. None: draw from all rays."""
        box = self.model.field.surface_box()
        if box is None or not (self.cfg.render.sample_in_box or self.model.occupancy is not None):
            return None
        near, far = near_far_box(self.train_rays.origins, self.train_rays.dirs, box[0], box[1])
        pool = (far > near).nonzero()[:, 0]
        if pool.numel() == 0:
            raise LtraceError("no training ray crosses the field's box (cameras looking away from the scene?)")
        return pool

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        """Adam (betas 0.9, 0.99) over the networks at ``lr`` and over each table at its own rate;
        tables with sparse gradients go to a second, lazy one (:class:`RowAdam`)."""
        cfg = self.cfg
        tables = self.model.field.table_parameters()
        ids = {id(p) for p, _, _, _ in tables}
        groups = [{"params": [p for p in self.model.parameters() if id(p) not in ids], "base_lr": cfg.lr}]
        dense, sparse = [], []
        for p, kind, scale, is_sparse in tables:
            group = {"params": [p], "base_lr": (cfg.lr_sdf if kind == "sdf" else cfg.lr_grid) * scale, "eps": 1e-15}
            (sparse if is_sparse else dense).append(group)
        optims: list[torch.optim.Optimizer] = [torch.optim.Adam(groups + dense, lr=cfg.lr, betas=(0.9, 0.99),
                                                                fused=True)]
        if sparse:
            optims.append(RowAdam(sparse, lr=cfg.lr, betas=(0.9, 0.99)))
        return optims

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        """Everything needed to continue bit for bit."""
        return {"step": self.step, "model": self.model.state_dict(), "optim": [o.state_dict() for o in self.optims],
                "generator": self.gen.get_state(), "history": self.history, "best_val": self.best_val,
                "stale": self.stale, "early_stopped": self.early_stopped, "growth_val": self.growth_val,
                "growth_step": self.growth_step,
                "wall_s": self.wall_s, "cpu_s": self.cpu_s, "config": self.cfg.to_dict()}

    def save_checkpoint(self) -> Path:
        """Write ``checkpoint.pt`` atomically (temp file + rename)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        path = self.out_dir / CHECKPOINT
        _atomic_torch_save(self.state(), path)
        return path

    def load_checkpoint(self, path: Path) -> None:
        """Restore a checkpoint written by :meth:`save_checkpoint` with the same config."""
        try:
            ck = torch.load(path, map_location=self.device, weights_only=False)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is one user-facing error
            raise LtraceError(f"cannot read checkpoint {path}: {type(exc).__name__}") from None
        if ck.get("config") != self.cfg.to_dict():
            raise LtraceError(f"checkpoint {path} was trained with another configuration; rerun without --resume")
        self.model.load_state_dict(ck["model"])
        for o, state in zip(self.optims, ck["optim"]):
            o.load_state_dict(state)
        self.gen.set_state(ck["generator"])
        self.step, self.history = int(ck["step"]), list(ck["history"])
        self.best_val, self.stale = float(ck["best_val"]), int(ck["stale"])
        self.early_stopped, self.wall_s = bool(ck["early_stopped"]), float(ck["wall_s"])
        self.growth_val, self.growth_step = ck["growth_val"], ck.get("growth_step", self.step)
        self.cpu_s = float(ck["cpu_s"])

    def _set_sharpness_floor(self) -> None:
        """The model's s floor for the current step (renders between steps use the same s)."""
        cfg = self.cfg
        self.model.s_floor.fill_(sharpness_floor(self.step, cfg.iters, math.exp(10.0 * cfg.init_variance),
                                                 cfg.sharpness_final))

    # ------------------------------------------------------------------ one step
    def _color_weights(self, alpha: torch.Tensor) -> torch.Tensor | None:
        """(R,) the color loss's weights of rays with mask values ``alpha`` (R,); None: all alike."""
        cfg = self.cfg
        if cfg.color_loss_on == "mask":
            return alpha
        w = cfg.color_background_weight
        return None if w == 1.0 else alpha + w * (1.0 - alpha)

    def train_step(self) -> dict[str, float]:
        """One optimization step on a random batch; returns loss terms and batch PSNR."""
        cfg, rays = self.cfg, self.train_rays
        self.model.field.set_progress(self.step, cfg.iters)
        factor = lr_factor(self.step, cfg.iters, cfg.warmup_frac, cfg.final_lr_ratio, cfg.lr_decay)
        for o in self.optims:
            for g in o.param_groups:
                g["lr"] = g["base_lr"] * factor
        occ = self.model.occupancy
        if occ is not None and self.step >= round(cfg.occ_warmup * cfg.iters) and self.step % cfg.occ_every == 0:
            occ.update(self.model.field, float(self.model.inv_s().detach()))
        pool = self.ray_pool
        idx = torch.randint(len(rays) if pool is None else len(pool), (cfg.batch_rays,), generator=self.gen,
                            device=self.device)
        if pool is not None:
            idx = pool[idx]
        rgb, alpha, origins, dirs = rays.rgb[idx], rays.alpha[idx], rays.origins[idx], rays.dirs[idx]
        out = render_rays(self.model.field, self.model.inv_s(), origins, dirs, self.background,
                          cfg.render, cos_anneal_ratio=cos_anneal_ratio(self.step, cfg.iters, cfg.anneal_frac),
                          perturb=True, generator=self.gen, create_graph=True, occupancy=occ)
        if cfg.loss_space == "srgb":
            err = (linear_to_srgb_t(out["color"].clamp(0.0, 1.0)) - linear_to_srgb_t(rgb.clamp(0.0, 1.0))).abs()
        else:
            err = (out["color"] - rgb).abs()
        color_loss = color_error_loss(err, self._color_weights(alpha), cfg.color_norm)
        eik = out["eikonal"]
        off_ray: list[torch.Tensor] = []                          # surface points off the rays (normal term)
        if cfg.eikonal_random_points > 0:
            lo, hi = torch.tensor(cfg.field.aabb, device=self.device, dtype=torch.float32)
            x = lo + (hi - lo) * torch.rand(cfg.eikonal_random_points, 3, generator=self.gen, device=self.device)
            sdf, g, _ = self.model.field.sdf_gradient(x, create_graph=True)
            eik = 0.5 * (eik + (g.norm(dim=-1) - 1.0).square().mean())
            if cfg.normal_smooth_band > 0:
                off_ray.append(projected_points(x, sdf, g, cfg.normal_smooth_band))
        loss = color_loss + cfg.eikonal_weight * eik
        terms = {"color": float(color_loss.detach()), "eikonal": float(eik.detach())}
        if cfg.hidden_area_weight > 0:
            area = hidden_area(x, sdf, g, self.camera_centres, cfg.hidden_area_width, float((hi - lo).prod()),
                               cfg.hidden_area_grazing_deg, cfg.hidden_area_inner_width)
            loss = loss + cfg.hidden_area_weight * area
            terms["hidden_area"] = float(area.detach())
        if cfg.mask_weight > 0:
            opaque = (cfg.mask_opaque if cfg.mask_half_thickness == 0 else
                      mask_opaque_level(float(self.model.inv_s().detach()), cfg.mask_half_thickness))
            m_loss = mask_loss(out["weight_sum"], alpha, opaque)
            loss = loss + cfg.mask_weight * m_loss
            terms["mask"] = float(m_loss.detach())
        if cfg.smooth_weight > 0 and hasattr(self.model.field, "smoothness"):
            sm = self.model.field.smoothness(self.gen, order=cfg.smooth_order)
            loss = loss + smoothness_factor(self.step, cfg.iters, cfg.smooth_final_ratio) * cfg.smooth_weight * sm
            terms["smooth"] = float(sm.detach())
        if cfg.normal_smooth_weight > 0:
            pts = torch.cat([surface_points(origins, dirs, out["depth"], out["weight_sum"]), *off_ray])
            ns = normal_smoothness(self.model.field, pts, cfg.normal_smooth_radius, self.gen,
                                   cfg.normal_smooth_norm)
            loss = loss + cfg.normal_smooth_weight * ns
            terms["normal_smooth"] = float(ns.detach())
        for o in self.optims:
            o.zero_grad(set_to_none=True)
        loss.backward()
        for o in self.optims:
            o.step()
        self.step += 1
        self._set_sharpness_floor()
        if self.step % MOMENT_GUARD_EVERY == 0:
            for o in self.optims:
                zero_vanishing_moments(o)
        se = (out["color"].detach().clamp(0, 1) - rgb).square().mean(-1)
        mse = float(se.mean() if cfg.color_loss_on != "mask" else (se * alpha).sum() / alpha.sum().clamp_min(1e-5))
        terms.update(loss=float(loss.detach()), psnr=-10.0 * math.log10(max(mse, 1e-12)), s=float(self.model.inv_s().detach()))
        return terms

    # ------------------------------------------------------------------ validation
    def validate(self) -> float:
        """Render the validation views (PNG of the first), return their mean PSNR (dB, sRGB, whole
        image; inside the mask with ``score_masked``)."""
        values = []
        for i, view in enumerate(self.val_views):
            r = render_view(self.model, view, self.background, self.cfg.render, hits=(i == 0))
            mask = view.alpha.numpy() if self.score_masked else None
            values.append(psnr(r["color"], view.rgb.numpy(), mask))
            if i == 0:
                (self.out_dir / "val").mkdir(parents=True, exist_ok=True)
                save_validation_png(self.out_dir / "val" / f"step_{self.step:06d}.png", r, view.rgb.numpy())
        return float(np.mean(values)) if values else float("nan")

    def _validate_and_record(self) -> float:
        """Validate, log it in the history and the early-stop counter, redraw the curve."""
        v = self.validate()
        self.history.append({"step": self.step, "val_psnr": v, "wall_s": self.wall_s, "cpu_s": self.cpu_s})
        if self.snapshots:
            (self.out_dir / SNAPSHOTS).mkdir(parents=True, exist_ok=True)
            _atomic_torch_save({"model": self.model.state_dict(), "step": self.step, "wall_s": self.wall_s,
                                "cpu_s": self.cpu_s}, self.out_dir / SNAPSHOTS / f"step_{self.step:06d}.pt")
        self._after_validation(v)
        save_curve_png(self.out_dir / "curve.png", self.history)
        return v

    def _gate_growth(self) -> None:
        """Before a step that activates a finer level: validate, and stop the growth for good when
        no validation since the previous activation (this one included) beat the one at that
        activation by more than ``min_delta_db``. The best of them, not the last, is compared: a
        new level first costs a few tenths of a dB while its noise settles."""
        field, cfg = self.model.field, self.cfg
        if (not cfg.grow_while_val_improves or not self.val_views or self.step == 0
                or field.scheduled_levels(self.step, cfg.iters) <= field.scheduled_levels(self.step - 1, cfg.iters)):
            return
        last = next((h for h in reversed(self.history) if "val_psnr" in h), None)
        # a periodic validation of this very state (the step before) is reused, not rendered again
        v = last["val_psnr"] if last is not None and last["step"] == self.step else self._validate_and_record()
        since = [h["val_psnr"] for h in self.history if "val_psnr" in h and h["step"] > self.growth_step]  # has v
        if self.growth_val is not None and not max(since) > self.growth_val + cfg.min_delta_db:
            field.stop_growth()
        else:
            self.growth_val, self.growth_step = v, self.step

    def _after_validation(self, value: float) -> None:
        if value > self.best_val + self.cfg.min_delta_db:
            self.best_val, self.stale = value, 0
        else:
            self.best_val = max(self.best_val, value)
            self.stale += 1
        if self.cfg.patience > 0 and self.stale >= self.cfg.patience:
            self.early_stopped = True

    # ------------------------------------------------------------------ loop
    def train(self, max_steps: int | None = None) -> TrainResult:
        """Train until ``cfg.iters`` (or early stop); ``max_steps`` pauses after that many steps
        of this call (checkpoint written), to be continued by another Trainer with
        :meth:`load_checkpoint`."""
        cfg = self.cfg
        stop_at = cfg.iters if max_steps is None else min(cfg.iters, self.step + max_steps)
        bar = _Progress(self.progress, cfg.iters, self.step)
        t0, wall0, c0, cpu0 = time.perf_counter(), self.wall_s, time.process_time(), self.cpu_s
        with bar:
            while self.step < stop_at and not self.early_stopped:
                self._gate_growth()
                terms = self.train_step()
                self.wall_s = wall0 + time.perf_counter() - t0
                self.cpu_s = cpu0 + time.process_time() - c0
                if self.step % 10 == 0 or self.step == cfg.iters:
                    self.history.append({"step": self.step, "loss": terms["loss"], "psnr": terms["psnr"],
                                         "s": terms["s"], "wall_s": self.wall_s, "cpu_s": self.cpu_s})
                if cfg.val_every > 0 and self.val_views and (self.step % cfg.val_every == 0 or self.step == cfg.iters):
                    self._validate_and_record()
                if cfg.ckpt_every > 0 and self.step % cfg.ckpt_every == 0:
                    self.save_checkpoint()
                bar.update(self.step, terms, self.best_val)
        self.save_checkpoint()
        finished = self.step >= cfg.iters or self.early_stopped
        return TrainResult(self.step, finished, self.early_stopped, self.best_val, self.wall_s, self.cpu_s)


class _Progress:
    """Rich progress bar with loss, PSNR, s and time left (silent when disabled)."""

    def __init__(self, enabled: bool, total: int, start: int) -> None:
        self.enabled = enabled
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
            self.p = Progress(TextColumn("fit-surface"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                              TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("left"),
                              TimeRemainingColumn())
            self.task = self.p.add_task("fit", total=total, completed=start, info="")

    def __enter__(self) -> "_Progress":
        if self.enabled:
            self.p.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.p.__exit__(*exc)

    def update(self, step: int, terms: dict[str, float], best_val: float) -> None:
        if self.enabled:
            val = f" val {best_val:.2f}" if math.isfinite(best_val) else ""
            info = f"loss {terms['loss']:.4f} psnr {terms['psnr']:.2f}{val} s {terms['s']:.0f}"
            self.p.update(self.task, completed=step, info=info)
