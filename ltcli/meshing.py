"""Mesh extraction from an SDF: chunked sampling, marching cubes in slabs, normals, colors, turntable
and renders from the dataset's cameras.

Memory stays bounded whatever the resolution: the SDF is sampled one slab of x-slices at a
time (``slab`` slices plus one shared slice), each slab is meshed by scikit-image's marching
cubes, and the slab meshes are joined by merging the identical vertices of the shared slices.
Frames: the box and the vertices are in the SDF's frame (the normalized world frame for fitted
surfaces); grid index (i, j, k) sits at ``lo + (hi - lo) * (i, j, k) / (res - 1)``.

Optional smoothing: the samples are low-passed by a Gaussian of standard deviation ``smooth``
(SDF-frame units) before marching cubes. Each slab is sampled with a halo of the kernel's radius,
so the result equals filtering the whole grid at once (``scipy.ndimage.gaussian_filter``, mode
"nearest"). A trilinear SDF grid's zero set has kinks and bumps at the scale of its voxels that
marching cubes at a finer resolution reproduces; a sigma of about half that voxel removes them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.ndimage import gaussian_filter
from skimage.measure import marching_cubes

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.io.images import linear_to_srgb
from ltcli.rays import camera_rays
from ltcli.sdf.base import SDF


def _axis(lo: np.ndarray, hi: np.ndarray, res: int, k: int) -> np.ndarray:
    return np.linspace(lo[k], hi[k], res)


def sdf_slabs(sdf: SDF, res: int, lo: np.ndarray, hi: np.ndarray, slab: int = 32, smooth: float = 0.0
              ) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (x0, values (n, res, res) float32 indexed [x, y, z]) covering x-slices x0..x0+n-1,
    consecutive slabs sharing one slice; sampled in float32 chunks of one slice at a time.
    ``smooth`` > 0: Gaussian-filtered with that sigma (SDF-frame units; see the module docstring)."""
    if res < 2:
        raise LtraceError(f"grid resolution must be >= 2, got {res}")
    if not smooth >= 0:
        raise LtraceError(f"the smoothing sigma must be >= 0, got {smooth}")
    xs, ys, zs = (_axis(lo, hi, res, k) for k in range(3))
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    plane = np.stack([yy.ravel(), zz.ravel()], -1).astype(np.float32)
    sigma = smooth * (res - 1) / (np.asarray(hi, np.float64) - np.asarray(lo, np.float64))   # voxels per axis
    halo = int(4.0 * sigma[0] + 0.5) if smooth > 0 else 0     # gaussian_filter's kernel radius (truncate 4)
    x0 = 0
    while x0 < res - 1:
        x1 = min(res - 1, x0 + slab)
        a, b = max(0, x0 - halo), min(res - 1, x1 + halo)
        vals = np.empty((b - a + 1, res, res), np.float32)
        for i, x in enumerate(xs[a:b + 1]):
            pts = np.concatenate([np.full((plane.shape[0], 1), x, np.float32), plane], 1)
            vals[i] = sdf(torch.from_numpy(pts)).numpy().reshape(res, res)
        if not np.isfinite(vals).all():
            raise LtraceError("the SDF returned NaN or inf values; the surface checkpoint is broken")
        if smooth > 0:
            vals = gaussian_filter(vals, tuple(sigma), mode="nearest")[x0 - a:x1 - a + 1]
        yield x0, vals
        x0 = x1


def sample_grid(sdf: SDF, res: int, lo: np.ndarray, hi: np.ndarray, out: np.ndarray, slab: int = 32) -> None:
    """Fill ``out`` (res, res, res), e.g. a ``np.memmap``, with the SDF samples in [z, y, x]
    order (``ltcli.sdf.GridSDF`` layout), one slab at a time."""
    for x0, vals in sdf_slabs(sdf, res, np.asarray(lo, np.float64), np.asarray(hi, np.float64), slab):
        out[:, :, x0:x0 + vals.shape[0]] = vals.transpose(2, 1, 0)


def extract_mesh(sdf: SDF, res: int, lo: np.ndarray, hi: np.ndarray, *, level: float = 0.0, slab: int = 32,
                 grid_out: np.ndarray | None = None, smooth: float = 0.0) -> trimesh.Trimesh:
    """Marching cubes of ``sdf`` = ``level`` over the box [lo, hi] at res^3 samples, optionally
    Gaussian-smoothed with sigma ``smooth`` (SDF-frame units).

    Faces are oriented outward (normals point to increasing SDF); vertex normals are the
    normalized SDF gradient at the vertices, or with ``smooth`` the mesh's own (area-weighted
    face normals, the smoothed surface's). ``grid_out`` (res, res, res), if given, receives the
    (smoothed) samples in [z, y, x] order (``ltcli.sdf.GridSDF`` layout; may be a ``np.memmap``).
    Raises LtraceError when the level set is empty."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    spacing = (hi - lo) / (res - 1)
    verts, faces, n_v = [], [], 0
    for x0, vals in sdf_slabs(sdf, res, lo, hi, slab, smooth):
        if grid_out is not None:
            grid_out[:, :, x0:x0 + vals.shape[0]] = vals.transpose(2, 1, 0)
        if vals.min() > level or vals.max() < level:
            continue
        v, f, _, _ = marching_cubes(vals, level=level, spacing=tuple(spacing))
        v = v + lo + np.array([x0 * spacing[0], 0.0, 0.0])
        verts.append(v)
        faces.append(f + n_v)                   # skimage winds them outward (toward increasing values)
        n_v += len(v)
    if not verts:
        raise LtraceError(f"the SDF has no zero crossing in the box {lo.tolist()}..{hi.tolist()} at {res}^3 "
                          "(empty or unconverged surface)")
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    mesh.merge_vertices(digits_vertex=9)
    mesh.remove_unreferenced_vertices()
    if smooth > 0:
        mesh.vertex_normals = np.array(mesh.vertex_normals)     # computed from the (outward) faces
        return mesh
    g = sdf.gradient(torch.from_numpy(np.asarray(mesh.vertices, np.float32))).numpy().astype(np.float64)
    mesh.vertex_normals = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    return mesh


def largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The connected piece of ``mesh`` (faces sharing an edge) with the most faces, as a new mesh
    (unreferenced vertices dropped, vertex normals and colors kept)."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    biggest = np.bincount(labels).argmax()
    return mesh.submesh([np.flatnonzero(labels == biggest)], append=True)


def vertex_colors(mesh: trimesh.Trimesh, radiance) -> np.ndarray:
    """sRGB uint8 (V, 4) colors from ``radiance(points (V,3), view_dirs (V,3)) -> linear (V,3)``,
    each vertex seen head-on (view direction = -normal)."""
    from ltcli.io.images import linear_to_srgb

    v = torch.from_numpy(np.asarray(mesh.vertices, np.float32))
    d = -torch.from_numpy(np.asarray(mesh.vertex_normals, np.float32))
    rgb = linear_to_srgb(np.clip(radiance(v, d).numpy(), 0.0, 1.0))
    return np.concatenate([np.round(rgb * 255), np.full((len(rgb), 1), 255)], 1).astype(np.uint8)


def _first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(face index (K,), ray index (K,)) of the first face each of N rays (origins, dirs (N, 3),
    mesh frame) meets, for the K rays that meet one: the mesh's cached ``mesh.ray`` intersector
    (Embree's; trimesh's pure-Python one without embreex), built once per mesh."""
    tri, idx = mesh.ray.intersects_id(origins, dirs, multiple_hits=False)[:2]
    return np.asarray(tri, np.int64), np.asarray(idx, np.int64)


def _shade(mesh: trimesh.Trimesh, hits: tuple[np.ndarray, np.ndarray], dirs: np.ndarray,
           colors: np.ndarray | None) -> np.ndarray:
    """(N, 3) sRGB-encoded floats in [0, 1] of N rays of unit ``dirs`` (N, 3) with their
    :func:`_first_hits`: Lambert shading from a head light, of ``colors`` (V, 3) per vertex in
    [0, 1] or a grey of 0.8; white where a ray misses."""
    tri, idx = hits
    img = np.ones((len(dirs), 3))
    if len(tri):
        n = mesh.face_normals[tri]
        shade = np.abs((n * dirs[idx]).sum(-1))[:, None]
        base = colors[mesh.faces[tri]].mean(1) if colors is not None else np.full((len(tri), 3), 0.8)
        img[idx] = np.clip(base * (0.25 + 0.75 * shade), 0, 1)
    return img


def _vertex_rgb(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(V, 3) vertex colors in [0, 1] (sRGB-encoded, as stored), or None when the mesh has none."""
    if mesh.visual.kind != "vertex":
        return None
    return np.asarray(mesh.visual.vertex_colors[:, :3], np.float64) / 255.0


def turntable(mesh: trimesh.Trimesh, n_views: int = 6, size: int = 256, elevation_deg: float = 25.0,
              up: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """A row of ``n_views`` renders (size, n_views * size, 3) sRGB-encoded floats in [0, 1],
    cameras orbiting the axis ``up`` (3,) (mesh frame; +Z by default) around the mesh's
    bounding-sphere centre, Lambert shading from a head light (vertex colors when the mesh has
    them, grey otherwise), white background."""
    centre = mesh.bounding_sphere.primitive.center
    radius = float(mesh.bounding_sphere.primitive.radius)
    dist = radius / np.sin(np.radians(20.0))
    colors = _vertex_rgb(mesh)
    t = (np.arange(size) + 0.5) / size * 2 - 1
    px, py = np.meshgrid(t, -t)
    tan = np.tan(np.radians(20.0))
    out = []
    el = np.radians(elevation_deg)
    axis = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e0 = np.cross(e1, axis)                       # (e0, e1, axis): right-handed; +X, +Y, +Z for up = +Z
    for k in range(n_views):
        az = 2 * np.pi * k / n_views
        eye = centre + dist * (np.cos(el) * (np.cos(az) * e0 + np.sin(az) * e1) + np.sin(el) * axis)
        fwd = (centre - eye) / np.linalg.norm(centre - eye)
        right = np.cross(fwd, axis)
        right /= np.linalg.norm(right)
        image_up = np.cross(right, fwd)
        d = fwd + tan * (px[..., None] * right + py[..., None] * image_up)
        d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 3)
        hits = _first_hits(mesh, np.broadcast_to(eye, d.shape), d)
        out.append(_shade(mesh, hits, d, colors).reshape(size, size, 3))
    return np.concatenate(out, axis=1)


def camera_views(mesh: trimesh.Trimesh, cameras: list[Camera], photos: list[np.ndarray]) -> np.ndarray:
    """One row per camera (OpenCV, the mesh's frame) of three panels, each (H, W, 3) at that
    camera's size: the mesh shaded grey, the mesh in its vertex colors (grey without them), both
    lit from the camera, and ``photos[i]`` (H, W, 3) linear RGB; sRGB-encoded floats in [0, 1],
    rows left-aligned on a white canvas of the widest row."""
    if not cameras or len(mesh.faces) == 0:
        raise LtraceError("camera_views: needs at least one camera and a mesh with faces")
    colors = _vertex_rgb(mesh)
    rows = []
    for cam, photo in zip(cameras, photos, strict=True):
        if photo.shape[:2] != (cam.height, cam.width):
            raise LtraceError(f"camera_views: photo {photo.shape[1]}x{photo.shape[0]} for a "
                              f"{cam.width}x{cam.height} camera")
        o, d = camera_rays(cam, dtype=np.float64)
        hits = _first_hits(mesh, o, d)
        grey = _shade(mesh, hits, d, None).reshape(cam.height, cam.width, 3)
        tint = grey if colors is None else _shade(mesh, hits, d, colors).reshape(cam.height, cam.width, 3)
        rows.append(np.concatenate([grey, tint, linear_to_srgb(np.clip(photo, 0, 1))], axis=1))
    width = max(r.shape[1] for r in rows)
    return np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=1.0) for r in rows])


def save_mesh_file(path: Path, mesh: trimesh.Trimesh) -> None:
    """Export by extension (.ply, .obj, .glb) through a temporary file in the same folder."""
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("ply", "obj", "glb"):
        raise LtraceError(f"mesh format must be ply, obj or glb, got '{fmt}'")
    tmp = path.with_name(path.stem + ".tmp." + fmt)
    mesh.export(tmp, file_type=fmt)
    tmp.replace(path)
