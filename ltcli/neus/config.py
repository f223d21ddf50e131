"""Training configuration (dataclass) and the ``fast`` / ``paper`` presets."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

from ltcli.errors import LtraceError
from ltcli.fields.config import FieldConfig
from ltcli.neus.renderer import RenderConfig
from ltcli.neus.schedule import PAPER_FINAL_RATIO, PAPER_WARMUP_FRAC

PRESETS = ("fast", "paper")


@dataclass
class TrainConfig:
    """Everything that determines a training run (with the seed and the data, bit for bit on CPU).

    Learning rates are peaks of the schedule (warm-up, then ``lr_decay`` to ``final_lr_ratio``);
    ``lr_sdf`` to dense SDF grids (per unit voxel size: the slope change per step), ``lr_grid``
    to feature grids, ``lr`` to everything else."""

    preset: str = "fast"
    iters: int = 3000
    batch_rays: int = 512
    lr: float = 5e-4
    lr_grid: float = 1e-2
    lr_sdf: float = 0.1
    warmup_frac: float = PAPER_WARMUP_FRAC
    final_lr_ratio: float = PAPER_FINAL_RATIO
    lr_decay: str = "cosine"                  # "cosine" (the paper) | "exp" (schedule.lr_factor)
    anneal_frac: float = 50.0 / 300.0          # NeuS: cos anneal over the first 50k of 300k
    init_variance: float = 0.3                # s = exp(10 * variance) at the start (NeuS: 0.3 -> s = 20)
    sharpness_final: float = 0.0              # > 0: s is kept above a floor rising log-linearly from
                                              # exp(10 init_variance) to this at the last step
    eikonal_weight: float = 0.1
    eikonal_random_points: int = 0            # extra uniform points in the box for the eikonal term
    mask_weight: float = 0.1
    mask_opaque: float = 0.999                # the mask loss takes opacities above this as this (no gradient)
    mask_half_thickness: float = 0.0          # > 0: ... above sigmoid(s h) instead, h this (world units): a
                                              # covered ray counts once its SDF reaches -h, whatever s is
    smooth_weight: float = 0.0                # grid smoothness prior (grid fields only)
    smooth_order: int = 1                     # ... on differences of order 1 (gradient) | 2 (slope change)
    normal_smooth_weight: float = 0.0         # surface normal smoothness at the rendered surface points (and
                                              # the projected ones of normal_smooth_band)
    normal_smooth_radius: float = 0.01        # ... offset std of its point pairs (world units)
    normal_smooth_norm: str = "l2"            # ... on the squared normal difference "l2" | its length "l1"
    smooth_final_ratio: float = 1.0           # smooth_weight falls log-linearly to this fraction of it
    normal_smooth_band: float = 0.0           # > 0: the eikonal term's random box points within this SDF
                                              # distance, projected onto the surface, join the normal term's
                                              # points (needs eikonal_random_points > 0)
    hidden_area_weight: float = 0.0           # weight of the area of the surface no training camera faces
                                              # (regularizers.hidden_area; needs eikonal_random_points > 0)
    hidden_area_width: float = 0.02           # ... its band's Gaussian std (world units)
    hidden_area_inner_width: float = 0.0      # ... > 0: that std inside the surface instead (thin parts)
    hidden_area_grazing_deg: float = 0.0      # ... cameras at most this far above the surface's tangent
                                              # plane do not count as facing it
    color_loss_on: str = "all"                # "all" pixels (composited on the background) | "mask"
    color_background_weight: float = 1.0      # color_loss_on "all": a pixel's color error weighs
                                              # alpha + this * (1 - alpha) (outside the masks: this)
    loss_space: str = "linear"                # color loss on "linear" radiance or "srgb"-encoded (as scored)
    color_norm: str = "l1"                    # color loss: "l1" | "l2" (squared, as PSNR scores; color_error_loss)
    occ_every: int = 16                       # occupancy grid (render.occupancy_res > 0): refresh period
    occ_warmup: float = 0.1                   # ... SDF-based culling from this fraction of iters (hull only before)
    seed: int = 0
    val_every: int = 500
    val_max_side: int = 400                   # validation renders are downscaled (block mean) to at most this side;
                                              # one ray per downscaled pixel is aliased: lego at 100 px (was the
                                              # default) scored 27.68 / 27.72 / 27.73 dB at steps 1500 / 2000 / 3000
                                              # while its 200 px view rose 26.56 / 27.62 / 28.20 (docs/geometry.md)
    ckpt_every: int = 500
    patience: int = 0                         # early stop after this many validations without gain (0: off)
    grow_while_val_improves: bool = True      # a scheduled finer level is activated only if a validation since
                                              # the previous one beat it by over min_delta_db (needs val views)
    min_delta_db: float = 0.0                 # a gain of more than this counts (growth gate, early stop)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)

    def to_dict(self) -> dict:
        """JSON-ready nested dict."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        d = dict(d)
        bad = set(d) - set(TrainConfig.__dataclass_fields__)
        if bad:
            raise LtraceError(f"unknown training config keys: {sorted(bad)}")
        fcfg = FieldConfig.from_dict(d.pop("field", {}))
        rcfg = RenderConfig(**d.pop("render", {}))
        return TrainConfig(field=fcfg, render=rcfg, **d)


def preset(name: str) -> TrainConfig:
    """``fast``: dense-grid field for CPUs; ``paper``: supplementary §3 (8x256 MLP, 1024 rays,
    150k iterations, 5e-4 -> 5e-5, 64 + 64 samples)."""
    if name == "fast":
        # occupancy marching + sRGB loss + 2048 rays (render.occupancy_res=64, loss_space=srgb,
        # batch_rays=2048) measured 16.00 dB test on lego 100x100 at 800 steps, below this
        # configuration's 17.45 dB at 600 (then with the linear loss): occupancy and 2048 rays stay overrides
        # lr_sdf 1.0, smooth_weight 0.05, mask_weight 1.0 (was 0.1, 1e-3, 0.1): blocks 64x64, 40 views,
        # 300 steps: test PSNR 17.95 -> 24.34 dB, Chamfer 5.1 -> 1.9 % of the diameter, NC 0.56 -> 0.66
        # (`ltrace run builtin:blocks?views=40&res=64 --until extract-mesh --set fit-surface.iters=300`)
        # visual-hull prior (field.prior_resolution 96) with lr_sdf 0.3: blocks, 100 views at 128x128,
        # 1500 steps: test PSNR 32.09 dB, Chamfer 1.08 %, NC 0.859 (hull with lr_sdf 1.0: 28.90 dB,
        # 0.955 %, 0.777); at 64x64 / 40 views / 300 steps without the hull: 24.34 dB, 1.94 %, 0.659
        # 1024 rays of 32 + 32 samples in the grid box (was 512 rays of 48 + 48 over the sphere chord):
        # blocks, 100 views at 128x128, 600 steps: same quality per ray seen, 1.5x the rays per second
        # (docs/geometry.md: the batch and sample ablation)
        # training rays drawn only among those crossing the box, radiance only at samples of weight
        # > 1e-4, color features at 48^3 + 96^3 (was 96^3): blocks, 600 steps: test PSNR 32.15 -> 34.94 dB,
        # Chamfer 0.0213 -> 0.0184, NC 0.858 -> 0.876 in 0.75x the time (docs/geometry.md)
        # smooth_weight 0.015 (was 0.05; the term pulls weakly textured surfaces toward the visual hull):
        # geometry bench, 2000 steps: Chamfer 0.935 / 1.075 / 1.270 -> 0.818 / 1.007 / 1.147 % (blocks /
        # thin / glossy), observed 0.608 / 0.492 / 0.829 -> 0.524 / 0.419 / 0.639 %, NC -0.004 to -0.010
        # normal smoothness 0.01 at radius 0.02 (was off): 600 steps, NC 0.875 / 0.934 / 0.870 -> 0.888 /
        # 0.941 / 0.888, Chamfer 0.0137 / 0.0198 / 0.0213 -> 0.0137 / 0.0200 / 0.0223 (docs/geometry.md)
        # color loss on sRGB-encoded values (the space PSNR scores) and decay to 1e-3 of the peak (was
        # linear, 0.1): 600 steps, blocks / thin / glossy test PSNR 34.12 / 34.16 / 33.07 -> 35.23 / 34.96 /
        # 33.95 dB, NC 0.888 / 0.941 / 0.888 -> 0.892 / 0.944 / 0.893, Chamfer 0.0137 / 0.0200 / 0.0223 ->
        # 0.0132 / 0.0202 / 0.0212; lego 100x100, 2000 steps: 25.32 -> 26.00 dB (docs/geometry.md)
        # grid smoothness falling to 0.3 of its weight over the run, and the normal term also at the
        # eikonal term's random points within 0.05 of the surface, projected onto it (was constant, rays'
        # surface points only): geometry bench, 2000 steps, blocks / glossy Chamfer 0.762 / 1.131 -> 0.584 /
        # 1.072 %, NC 0.920 / 0.911 -> 0.916 / 0.920, observed Chamfer 0.469 / 0.576 -> 0.448 / 0.471 %
        # (glossy seed 1: 1.151 / 0.911 -> 0.976 / 0.917; thin level); lego make-bench 28.74 -> 29.35 dB
        # (docs/geometry.md, session 19)
        # the least-area prior on the surface no training camera faces, weight 0.01 (was off): geometry
        # bench, 2000 steps, blocks / glossy / thin Chamfer 0.584 / 1.072 / 1.028 -> 0.559 / 0.745 / 0.932 %,
        # NC 0.916 / 0.920 / 0.961 -> 0.925 / 0.921 / 0.960 (glossy seed 1: 0.976 -> 0.767 %) (docs/geometry.md,
        # session 20)
        # 8192 random box points (was 2048) for the eikonal, normal-band and least-area terms, the least-area
        # weight 0.03 (was 0.01): geometry bench, 2000 steps, blocks / glossy / thin Chamfer 0.559 / 0.745 / 0.932
        # -> 0.576 / 0.574 / 0.575 %, NC 0.925 / 0.921 / 0.960 -> 0.921 / 0.927 / 0.960, test PSNR -0.7 / -0.6
        # / -0.15 dB (seed 1: 0.586 / 0.767 / 0.921 -> 0.596 / 0.660 / 0.540 %); ~1.08x the time per step
        # late in a blocks fit, 1.6x the demo's fit time (docs/geometry.md, session 21)
        # the grid prior on second differences (smooth_order 2: the slope change between nodes, which a
        # smooth departure from the visual hull does not pay) and the least-area weight back at 0.01 (was
        # first differences, 0.03): geometry bench, 2000 steps, seeds 0 / 1, blocks Chamfer 0.644 / 0.594 ->
        # 0.548 / 0.522 %, glossy 0.656 / 0.601 -> 0.525 / 0.552 %, thin 0.597 / 0.570 -> 0.618 / 0.554 %,
        # NC +0.003 to +0.010, observed Chamfer +1 to -23 %, test PSNR +0.2 to +1.0 dB (docs/geometry.md,
        # session 23)
        # the mask loss takes rays of at least 0.99 opacity as covered (mask_opaque 0.99, was 0.999, which thickens
        # thin parts until s h = ln 999) and the least-area weight 0.005 (was 0.01): geometry bench, 2000 steps,
        # seed 0, blocks / glossy / thin Chamfer 0.548 / 0.525 / 0.618 -> 0.494 / 0.530 / 0.449 %, NC 0.930 / 0.934
        # / 0.969 -> 0.930 / 0.928 / 0.971, observed Chamfer -3 / -7 / -18 % (docs/geometry.md, session 24)
        # a third of the eikonal weight (0.03, was 0.1) with the mask loss's level following s (mask_half_thickness
        # 0.022 = ln 99 / 210, the 0.99 level at the old final s; the lower weight ends at s ~ 165, where a fixed 0.99
        # sagged thin's plate: 0.578 %): geometry bench, 2000 steps, seeds 0 / 1, blocks Chamfer 0.494 / 0.515 ->
        # 0.431 / 0.468 %, glossy 0.530 / 0.536 -> 0.504 / 0.497 %, thin 0.449 / 0.484 -> 0.445 / 0.446 %, NC +0.001 to
        # +0.012, test PSNR +0.04 to +0.66 dB (docs/geometry.md, session 25)
        # cubic voxels (field.cubic_cells, levels shaped to the box; lego's since session 14): geometry bench, 2000
        # steps, seed 0, blocks / glossy / thin Chamfer 0.431 / 0.504 / 0.445 -> 0.410 / 0.504 / 0.435 %, NC 0.936 /
        # 0.938 / 0.973 -> 0.939 / 0.946 / 0.971 (seed 1: Chamfer 0.468 / 0.497 / 0.446 -> 0.411 / 0.522 / 0.424 %, NC
        # 0.936 / 0.941 / 0.972 -> 0.938 / 0.945 / 0.972) (docs/geometry.md, session 26)
        # the normal term on the length of the normal difference (normal_smooth_norm "l1", was the square):
        # geometry bench, 2000 steps, seed 0, blocks / glossy / thin Chamfer 0.410 / 0.504 / 0.435 -> 0.421 /
        # 0.494 / 0.427 %, NC 0.939 / 0.946 / 0.971 -> 0.942 / 0.949 / 0.974 (seed 1: Chamfer 0.411 / 0.522 /
        # 0.424 -> 0.413 / 0.508 / 0.466 %, NC 0.938 / 0.945 / 0.972 -> 0.942 / 0.957 / 0.974); observed
        # Chamfer lower on all six fits (docs/geometry.md, session 27)
        # 2048 rays per step (was 1024; the step's fixed costs, the box points' terms and the dense tables' Adam
        # updates, dominate, so a step costs 1.2-2.0x the CPU): geometry bench, 2000 steps, seeds 0 / 1, test PSNR
        # +0.07 to +1.71 dB on all six fits, blocks Chamfer 0.421 / 0.413 -> 0.411 / 0.470 %, glossy 0.494 / 0.508
        # -> 0.504 / 0.492 %, thin 0.427 / 0.466 -> 0.366 / 0.364 %, NC 0.942 / 0.942 -> 0.945 / 0.939, 0.949 /
        # 0.957 -> 0.955 / 0.955, 0.974 / 0.974 -> 0.978 / 0.978 (docs/geometry.md, session 28); with session 29's
        # faster trilinear kernels each scene's fit and mesh took 7.9-9.6 min alone on two threads at seed 0 (blocks
        # 0.404 % / 0.945, glossy 0.505 / 0.954, thin 0.374 / 0.977), thin's at seed 1 8.8 min (docs/geometry.md,
        # session 29)
        # the gradient pass only within 10 / s of the zero level by the up-sampling's SDF, with a quarter of the
        # other samples for the eikonal term (render.grad_band 10, grad_band_eikonal 0.25), and one radiance decode
        # per ray (render.deferred_shading; both were off): geometry bench, 2000 steps, seeds 0 / 1 one thread two at
        # a time, blocks Chamfer 0.407 / 0.416 %, NC 0.944 / 0.944, glossy 0.495 / 0.499 %, 0.955 / 0.957, thin 0.360
        # / 0.375 %, 0.977 / 0.977 (session 29's preset: 0.404 / 0.402, 0.945 / 0.945; 0.505 / 0.506, 0.954 / 0.956;
        # 0.374 / 0.369, 0.977 / 0.978); blocks alone on two threads fit 388 s against 555 (0.399 % / 0.945)
        # (docs/geometry.md, session 30)
        # a quarter of the color loss's weight outside the masks (color_background_weight 0.25, was 1) and 4096 rays
        # per step (was 2048): geometry bench, 2000 steps, seed 0, one thread two at a time, blocks / glossy / thin
        # Chamfer 0.387 / 0.450 / 0.361 -> 0.384 / 0.406 / 0.408 %, NC 0.9454 / 0.9530 / 0.9775 -> 0.9498 / 0.9547 /
        # 0.9792, observed Chamfer 0.343 / 0.312 / 0.155 -> 0.305 / 0.272 / 0.125 %; with the outside weight 0 thin's
        # unseen underside sags (0.516 %), and so it does with 2048 rays at 0.25 (0.514 %) (docs/geometry.md,
        # session 38)
        return TrainConfig(preset="fast", iters=2000, batch_rays=4096, lr=5e-3, lr_grid=2e-2, lr_sdf=0.3,
                           warmup_frac=0.02, final_lr_ratio=1e-3, loss_space="srgb",
                           anneal_frac=0.1, eikonal_weight=0.03, eikonal_random_points=8192,
                           smooth_weight=0.015, smooth_order=2, smooth_final_ratio=0.3, normal_smooth_weight=0.01,
                           normal_smooth_norm="l1", normal_smooth_radius=0.02, normal_smooth_band=0.05,
                           hidden_area_weight=0.005, color_background_weight=0.25,
                           mask_weight=1.0, mask_half_thickness=0.022, ckpt_every=100,
                           field=FieldConfig(kind="grid", prior_resolution=96, color_resolutions=(48, 96),
                                             cubic_cells=True),
                           render=RenderConfig(n_samples=32, n_importance=32, up_sample_steps=2, sample_in_box=True,
                                               min_shade_weight=1e-4, grad_band=10.0, deferred_shading=True))
    if name == "paper":
        return TrainConfig(preset="paper", iters=150_000, batch_rays=1024, lr=5e-4, lr_grid=5e-4, lr_sdf=5e-4,
                           field=FieldConfig(kind="mlp"), render=RenderConfig(64, 64, 4), val_every=5000,
                           ckpt_every=5000)
    raise LtraceError(f"unknown preset '{name}' (choose from {', '.join(PRESETS)})")
