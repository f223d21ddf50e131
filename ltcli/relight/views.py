"""One view's relight pipeline: camera-ray hits on the surface, visibility from the hits to the
light texels, the material at the hits, shading under every light, images.

Frames: normalized world frame (+Z up); cameras OpenCV (``ltcli.cameras``). Images are linear
RGB (H, W, 3) float32; pixels whose camera ray misses the surface show ``background``. The work
runs in chunks of hit points so memory stays O(chunk x light texels) whatever the image size.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from ltcli.cameras import Camera
from ltcli.lights import LightGrid
from ltcli.rays import camera_rays
from ltcli.relight.render import SpecularFn, relight_points
from ltcli.sdf.base import SDF
from ltcli.tracing.camera import trace_surface
from ltcli.tracing.ltrace import trace_visibility
from ltcli.tracing.mesh import MeshCaster, mesh_visibility
from ltcli.tracing.pairs import front_facing_cos
from ltcli.tracing.params import LTraceParams, start_distances
from ltcli.tracing.volume import VolumeParams, volume_visibility

#: points (P, 3) -> (albedo (P, 3) linear in [0, 1], f_spec at pairs or None for a matte surface)
Material = Callable[[torch.Tensor], tuple[torch.Tensor, SpecularFn | None]]
#: points (P, 3), unit normals (P, 3), unit light directions (L, 3) -> V (P, L) float32 in [0, 1]
VisibilityFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class ViewHits:
    """Camera-ray hits of one view: ``pixel`` (P,) row-major pixel index into height x width;
    ``points`` (P, 3), unit ``normals`` (P, 3), unit ``view_dirs`` (P, 3) from the point toward
    the camera; all float32, normalized world frame."""

    height: int
    width: int
    pixel: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    view_dirs: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels whose ray hit the surface."""
        m = np.zeros(self.height * self.width, bool)
        m[self.pixel] = True
        return m.reshape(self.height, self.width)


def view_hits(sdf: SDF, cam: Camera, *, radius: float = 1.0, max_steps: int = 256, eps: float = 1e-4) -> ViewHits:
    """First surface hit of every pixel centre's ray (``ltcli.tracing.camera.trace_surface``:
    sphere tracing refined on a sign-change bracket) with its SDF normal."""
    o, d = camera_rays(cam)
    hit, _, pts, nrm = trace_surface(sdf, o, d, sphere_radius=radius, iters=max_steps, eps=eps)
    idx = np.flatnonzero(hit)
    return ViewHits(cam.height, cam.width, idx.astype(np.int64), pts[idx], nrm[idx], -d[idx].astype(np.float32))


#: (view name, camera) -> the view's surface hits
HitsFn = Callable[[str, Camera], ViewHits]


def sdf_hits(sdf: SDF) -> HitsFn:
    """Camera hits by sphere tracing ``sdf`` (``view_hits``)."""
    return lambda name, cam: view_hits(sdf, cam)


def mesh_hits(caster: MeshCaster) -> HitsFn:
    """Camera hits as Embree first hits on a mesh, normals the face normals turned toward the camera."""

    def fn(name: str, cam: Camera) -> ViewHits:
        o, d = camera_rays(cam)
        hit, t, face = caster.first_hit(o, d)
        idx = np.flatnonzero(hit)
        pts = (o[idx] + t[idx, None] * d[idx]).astype(np.float32)
        fn_ = caster.mesh.face_normals[face[idx]]
        nrm = np.where(((fn_ * d[idx]).sum(1) > 0)[:, None], -fn_, fn_).astype(np.float32)
        return ViewHits(cam.height, cam.width, idx.astype(np.int64), pts, nrm, -d[idx].astype(np.float32))

    return fn


def ltrace_visibility(sdf: SDF, params: LTraceParams, backend: str = "auto") -> VisibilityFn:
    """L-Tracing (``ltcli.tracing.ltrace.trace_visibility``) as a VisibilityFn (binary V)."""

    def fn(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return trace_visibility(sdf, points, normals, dirs, params, backend=backend).vis.astype(np.float32)

    return fn


def mesh_visibility_fn(mesh: trimesh.Trimesh) -> VisibilityFn:
    """Exact ray casting against ``mesh`` (Embree, ``ltcli.tracing.mesh``) as a VisibilityFn."""
    caster = MeshCaster(mesh)

    def fn(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return mesh_visibility(caster, points, normals, dirs).vis.astype(np.float32)

    return fn


def mesh_reference_visibility(mesh: trimesh.Trimesh, tolerance: float = 0.01, radius: float = 1.1) -> VisibilityFn:
    """Exact visibility on a reference mesh for points that lie only *near* it (hits on a fitted
    or baked surface): a ray from outside, x + T w with T where it leaves the sphere of
    ``radius``, cast toward x; visible iff it reaches x's neighbourhood first: no hit, or a first
    hit at most ``tolerance`` above x's tangent plane ((T - t) (n . w) <= tolerance, scene
    units). A shadow ray leaving x itself hits the reference's surface at once whenever x sits a
    little inside it (7.6 % of the pairs of a 48^3 baked icosphere at 32 px, measured)."""
    caster = MeshCaster(mesh)
    params = LTraceParams(sphere_radius=radius)

    def fn(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        out = np.zeros((points.shape[0], dirs.shape[0]), np.float32)
        cos_all = front_facing_cos(normals, dirs)
        pi, li = np.nonzero(cos_all > 0)
        cos = cos_all[pi, li]
        start = start_distances(points[pi], dirs[li], params)
        hit, t, _ = caster.first_hit(points[pi] + start[:, None] * dirs[li], -dirs[li])
        out[pi, li] = (~hit | ((start - t) * cos <= tolerance)).astype(np.float32)
        return out

    return fn


def volume_visibility_fn(sdf: SDF, params: VolumeParams) -> VisibilityFn:
    """NeuS volume integration along the shadow rays (``ltcli.tracing.volume``), V in [0, 1]."""

    def fn(points: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        return volume_visibility(sdf, points, normals, dirs, params)

    return fn


@dataclass
class ViewRender:
    """``images[j]``: linear (H, W, 3) under light j; ``albedo`` (H, W, 3) (background where no hit);
    ``mask`` (H, W) bool hits; ``mean_visibility`` (H, W) mean V over front-lit texels (0 off the surface);
    ``vis_counts``: with a reference visibility, counts over the front-lit (hit, texel) pairs:
    ``pairs``, ``agree`` (both visible or both occluded, V thresholded at 0.5), ``false_shadow``
    (occluded here, visible in the reference), ``false_light`` (the opposite); else empty."""

    images: list[np.ndarray]
    albedo: np.ndarray
    mask: np.ndarray
    mean_visibility: np.ndarray
    vis_counts: dict[str, int] = field(default_factory=dict)


@torch.no_grad()
def render_view(hits: ViewHits, material: Material, lights: Sequence[np.ndarray], grid: LightGrid,
                visibility: VisibilityFn | None, background: np.ndarray, chunk: int = 16384,
                progress: Callable[[int], None] | None = None, reference: VisibilityFn | None = None,
                stored_vis: np.ndarray | None = None) -> ViewRender:
    """Shade the hits of one view under every light ((L, 3) each on ``grid``); ``visibility`` None
    means every light is visible (a convex object). ``progress(n)`` after each chunk of n hits.
    ``reference`` (e.g. exact ray casting on a ground-truth mesh) is traced at the same pairs and
    compared with ``visibility`` (``ViewRender.vis_counts``). ``stored_vis`` (P, L): visibility
    already traced for these hits (a visibility artifact's maps), used instead of ``visibility``."""
    if stored_vis is not None and stored_vis.shape != (hits.pixel.shape[0], grid.n):
        raise ValueError(f"stored visibility {stored_vis.shape} does not match ({hits.pixel.shape[0]}, {grid.n})")
    n_px = hits.height * hits.width
    bg = np.asarray(background, np.float32).reshape(1, 3)
    outs = [np.repeat(bg, n_px, axis=0) for _ in lights]
    albedo_img = np.repeat(bg, n_px, axis=0)
    mean_vis = np.zeros(n_px, np.float32)
    lights_t = [torch.from_numpy(np.array(light, np.float32)) for light in lights]
    dirs = grid.directions.astype(np.float32)
    counts = dict.fromkeys(("pairs", "agree", "false_shadow", "false_light"), 0) if reference is not None else {}
    for s in range(0, hits.pixel.shape[0], chunk):
        sl = slice(s, min(s + chunk, hits.pixel.shape[0]))
        p, n, wo = (torch.from_numpy(a[sl]) for a in (hits.points, hits.normals, hits.view_dirs))
        vis = None
        front = (hits.normals[sl] @ dirs.T) > 0
        if stored_vis is not None or visibility is not None:
            v = stored_vis[sl] if stored_vis is not None else visibility(hits.points[sl], hits.normals[sl], dirs)
            vis = torch.from_numpy(np.ascontiguousarray(v, np.float32))
            mean_vis[hits.pixel[sl]] = (v * front).sum(1) / np.maximum(front.sum(1), 1)
        else:
            v = np.ones(front.shape, np.float32)
            mean_vis[hits.pixel[sl]] = 1.0
        if reference is not None:
            mine = v[front] >= 0.5
            ref = reference(hits.points[sl], hits.normals[sl], dirs)[front] >= 0.5
            counts["pairs"] += int(front.sum())
            counts["agree"] += int((mine == ref).sum())
            counts["false_shadow"] += int((~mine & ref).sum())
            counts["false_light"] += int((mine & ~ref).sum())
        albedo, spec = material(p)
        for out, img in zip(outs, relight_points(n, wo, albedo, lights_t, grid, vis=vis, specular=spec, chunk=chunk)):
            out[hits.pixel[sl]] = img.numpy()
        albedo_img[hits.pixel[sl]] = albedo.numpy()
        if progress is not None:
            progress(sl.stop - sl.start)
    shape = (hits.height, hits.width, 3)
    return ViewRender([o.reshape(shape) for o in outs], albedo_img.reshape(shape), hits.mask,
                      mean_vis.reshape(hits.height, hits.width), counts)


def constant_material(albedo: Sequence[float]) -> Material:
    """A matte material of one RGB albedo everywhere (closed-form tests, OLAT checks)."""
    a = torch.as_tensor(np.asarray(albedo, np.float32))

    def fn(points: torch.Tensor) -> tuple[torch.Tensor, SpecularFn | None]:
        return a.expand(points.shape[0], 3).to(points.dtype), None

    return fn


def factorizer_material(model: torch.nn.Module) -> Material:
    """The factors of a trained ``ltcli.factorize.train.Factorizer``: its albedo net and specular
    model (``spec.params`` at the points, ``spec.brdf`` at the pairs; None for Lambert)."""

    def fn(points: torch.Tensor) -> tuple[torch.Tensor, SpecularFn | None]:
        x = points.float()
        albedo = model.albedo(x)
        if model.spec.n_params == 0:
            return albedo, None
        params = model.spec.params(x)

        def spec(idx: torch.Tensor, n: torch.Tensor, wi: torch.Tensor, wo: torch.Tensor) -> torch.Tensor:
            return model.spec.brdf(params[idx], n, wi, wo)

        return albedo, spec

    return fn
