"""The built-in procedural scenes and user meshes, as lists of :class:`~ltcli.synth.geometry.Part`.

World frame: +Z up, everything inside the unit sphere (radius <= ``RADIUS``). Every scene is a
union of closed surfaces that do not intersect one another (the parts of ``blocks`` share
boundaries on one closed voxel surface), so :func:`gt_mesh` is watertight and an exact SDF exists.

- ``blocks``: one voxel solid (4 cm voxels) with studs, a tower with a deep well, blind holes in
  the base, a table whose roof overhangs its legs and a cantilevered arm: deep concavities and
  cast shadows.
- ``thin``: leaning sticks (capsules, radius 1.2-2.5 cm) and bent leaf-like sheets (1.2 cm thick)
  over a plate: stresses sphere tracing (grazing steps, thin occluders).
- ``glossy``: smooth curved solids (sphere, torus, capsule, ellipsoid) with low roughness on a
  plate.

Materials are Mitsuba's ``principled`` BSDF (metallic 0) with per-part roughness and specular.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from ltcli.errors import LtraceError
from ltcli.io import meshes
from ltcli.synth.geometry import EDGE, Part, part_from_mesh, procedural_albedo, subdivided, voxel_surface

RADIUS = 0.9  # user meshes are scaled so that their farthest vertex is this far from the origin
VOXEL = 0.04


# blocks' voxel boxes (lo, hi) that are carved out of it: blind holes in the base, 8 x 8 cm and 8 cm
# deep (the last one under the table top), and the tower's well, 8 x 8 cm and 36 cm deep
BLOCKS_CAVITIES: dict[str, list[tuple[tuple[int, int, int], tuple[int, int, int]]]] = {
    "holes": [((i, j, 1), (i + 2, j + 2, 3)) for i, j in [(14, 3), (14, 10), (3, 15), (9, 26), (26, 15)]],
    "well": [((6, 6, 4), (8, 8, 13))],
}
BLOCKS_ORIGIN = np.array([-0.6, -0.6, -0.3])               # world position of voxel corner (0, 0, 0)


def cavity_boxes(name: str) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """The carved-out boxes of built-in scene ``name`` by kind, as (lo (3,), hi (3,)) corners in
    its world frame (the frame of ``gt_mesh``, before a dataset's normalization): only
    ``blocks`` has any. Few training pixels see into its holes and well, and those are darker
    than the base's top, so the images barely constrain them (docs/geometry.md, session 28)."""
    if name != "blocks":
        return {}
    return {kind: [(BLOCKS_ORIGIN + VOXEL * np.array(lo), BLOCKS_ORIGIN + VOXEL * np.array(hi)) for lo, hi in boxes]
            for kind, boxes in BLOCKS_CAVITIES.items()}


def _box(lo, hi) -> tuple[slice, slice, slice]:
    return tuple(slice(a, b) for a, b in zip(lo, hi))  # type: ignore[return-value]


def blocks() -> list[Part]:
    """Blocky scene: voxel grid 30 x 30 x 15 (x, y in [-0.6, 0.6], z in [-0.3, 0.3])."""
    occ = np.zeros((30, 30, 15), bool)
    lab = np.zeros(occ.shape, np.int64)

    def put(lo, hi, label, value=True):
        occ[_box(lo, hi)] = value
        if value:
            lab[_box(lo, hi)] = label

    put((1, 1, 0), (29, 29, 3), 0)                          # base slab, 12 cm
    for lo, hi in BLOCKS_CAVITIES["holes"]:
        put(lo, hi, 0, False)
    put((3, 3, 3), (11, 11, 13), 1)                         # tower, 40 cm tall
    for lo, hi in BLOCKS_CAVITIES["well"]:
        put(lo, hi, 1, False)
    put((17, 3, 3), (27, 12, 6), 2)                         # studded block
    for i in range(18, 26, 4):
        for j in range(4, 11, 3):
            put((i, j, 6), (i + 2, j + 2, 7), 2)            # studs 8 x 8 x 4 cm
    put((16, 17, 3), (18, 19, 10), 3)                       # table legs
    put((24, 17, 3), (26, 19, 10), 3)
    put((16, 24, 3), (18, 26, 10), 3)
    put((24, 24, 3), (26, 26, 10), 3)
    put((14, 15, 10), (28, 28, 12), 3)                      # table top overhanging the legs
    put((3, 17, 3), (6, 20, 11), 4)                         # post with a cantilevered arm
    put((6, 17, 9), (12, 20, 11), 4)
    v, f, fl = voxel_surface(occ, lab, VOXEL, BLOCKS_ORIGIN)
    v, f, src = trimesh.remesh.subdivide_to_size(v, f, max_edge=EDGE, return_index=True)
    fl = fl[src]
    looks = [  # (name, base, accent, bsdf, roughness)
        ("base", (0.55, 0.52, 0.45), (0.20, 0.18, 0.15), "principled", 0.7),
        ("tower", (0.70, 0.25, 0.10), (0.75, 0.60, 0.20), "principled", 0.35),
        ("studded", (0.15, 0.35, 0.70), (0.60, 0.70, 0.75), "principled", 0.2),
        ("table", (0.30, 0.55, 0.20), (0.05, 0.15, 0.05), "principled", 0.3),
        ("arm", (0.78, 0.75, 0.70), (0.40, 0.05, 0.30), "principled", 0.5),
    ]
    parts = []
    for label, (name, base, accent, bsdf, rough) in enumerate(looks):
        sub = trimesh.Trimesh(v, f[fl == label], process=False)
        sub.remove_unreferenced_vertices()
        alb = procedural_albedo(sub.vertices, np.array(base), np.array(accent), 5.0, seed=label)
        parts.append(Part(name, np.asarray(sub.vertices, float), np.asarray(sub.faces, np.int64), alb,
                          bsdf=bsdf, roughness=rough, smooth=False))
    return parts


def _plate(size: float, thickness: float, top: float) -> trimesh.Trimesh:
    return trimesh.creation.box([size, size, thickness],
                                trimesh.transformations.translation_matrix([0, 0, top - thickness / 2]))


def _oriented(mesh: trimesh.Trimesh, axis: np.ndarray, center: np.ndarray) -> trimesh.Trimesh:
    """Rotate a mesh built along +Z to ``axis`` and move its origin to ``center``."""
    m = mesh.copy()
    rot = trimesh.geometry.align_vectors([0, 0, 1], axis / np.linalg.norm(axis))
    m.apply_transform(rot)
    m.apply_translation(center)
    return m


def _leaf(length: float, width: float, thickness: float, bend: float) -> trimesh.Trimesh:
    """A closed thin sheet: a flattened ellipsoid along +X, bent by z += bend * x^2."""
    m = trimesh.creation.icosphere(4)
    m.apply_scale([length / 2, width / 2, thickness / 2])
    v = m.vertices.copy()
    v[:, 2] += bend * v[:, 0] ** 2
    return trimesh.Trimesh(v, m.faces, process=False)


def thin() -> list[Part]:
    """Sticks and leaves over a plate at z = -0.5."""
    parts = [part_from_mesh("plate", _plate(1.1, 0.04, -0.5), (0.45, 0.45, 0.42), (0.12, 0.12, 0.12),
                            freq=3.0, seed=10, bsdf="principled", roughness=0.6, specular=0.3)]
    sticks = [  # (foot x, y, lean direction, length, radius)
        (-0.30, -0.25, (0.25, 0.10, 1.0), 0.95, 0.020),
        (0.05, -0.30, (-0.15, 0.30, 1.0), 0.90, 0.015),
        (0.30, 0.00, (-0.35, -0.05, 1.0), 1.00, 0.025),
        (-0.05, 0.30, (0.10, 0.30, 1.0), 0.85, 0.012),
        (-0.35, 0.20, (0.60, 0.05, 1.0), 0.80, 0.018),
    ]
    for n, (x, y, lean, length, r) in enumerate(sticks):
        axis = np.array(lean, float) / np.linalg.norm(lean)
        foot = np.array([x, y, -0.5 + 0.01])
        cap = trimesh.creation.capsule(height=length - 2 * r, radius=r, count=[12, 24])
        cap.apply_translation([0, 0, length / 2])                    # foot at the origin
        m = _oriented(cap, axis, foot)
        parts.append(part_from_mesh(f"stick{n}", m, (0.35, 0.22, 0.10), (0.60, 0.45, 0.25),
                                    freq=8.0, seed=20 + n, bsdf="principled", roughness=0.5 + 0.08 * n, smooth=True))
    leaves = [  # (center, yaw deg, pitch deg, length, width, bend)
        ((-0.35, 0.05, 0.42), 20, 15, 0.40, 0.16, 0.8),
        ((0.20, 0.20, 0.18), 130, -10, 0.36, 0.14, -0.9),
        ((0.10, -0.25, -0.05), 250, 25, 0.32, 0.12, 1.2),
        ((-0.25, 0.30, 0.05), 75, -20, 0.30, 0.12, 0.6),
    ]
    for n, (c, yaw, pitch, length, width, bend) in enumerate(leaves):
        m = _leaf(length, width, 0.012, bend)
        m.apply_transform(trimesh.transformations.euler_matrix(0, np.radians(pitch), np.radians(yaw), "sxyz"))
        m.apply_translation(c)
        parts.append(part_from_mesh(f"leaf{n}", m, (0.15, 0.45, 0.08), (0.55, 0.70, 0.15),
                                    freq=10.0, seed=30 + n, bsdf="principled", roughness=0.45, smooth=True))
    return parts


def glossy() -> list[Part]:
    """Smooth glossy solids resting (1 cm above) on a plate whose top is at z = -0.35."""
    top = -0.35
    parts = [part_from_mesh("plate", _plate(1.2, 0.06, top), (0.70, 0.70, 0.68), (0.25, 0.25, 0.30),
                            freq=2.5, seed=40, bsdf="principled", roughness=0.3, specular=0.6)]
    sphere = trimesh.creation.icosphere(4, radius=0.26)
    sphere.apply_translation([-0.25, -0.22, top + 0.01 + 0.26])
    torus = trimesh.creation.torus(major_radius=0.2, minor_radius=0.07, major_sections=64, minor_sections=24)
    torus.apply_translation([0.28, -0.12, top + 0.01 + 0.07])
    capsule = _oriented(trimesh.creation.capsule(height=0.36, radius=0.09, count=[24, 24]),
                        np.array([1.0, 0.6, 0.0]), np.array([0.05, 0.35, top + 0.01 + 0.09]))
    ellipsoid = trimesh.creation.icosphere(4)
    ellipsoid.apply_scale([0.12, 0.12, 0.22])
    ellipsoid.apply_translation([0.38, 0.30, top + 0.01 + 0.22])
    looks = [("sphere", sphere, (0.75, 0.10, 0.08), (0.78, 0.70, 0.10), "principled", 0.08),
             ("torus", torus, (0.10, 0.30, 0.75), (0.05, 0.05, 0.20), "principled", 0.15),
             ("capsule", capsule, (0.75, 0.75, 0.72), (0.20, 0.50, 0.30), "principled", 0.05),
             ("ellipsoid", ellipsoid, (0.60, 0.35, 0.70), (0.30, 0.10, 0.45), "principled", 0.25)]
    for n, (name, m, base, accent, bsdf, rough) in enumerate(looks):
        parts.append(part_from_mesh(name, m, base, accent, freq=5.0, seed=50 + n, bsdf=bsdf,
                                    roughness=rough, smooth=True))
    return parts


BUILTIN: dict[str, Callable[[], list[Part]]] = {"blocks": blocks, "thin": thin, "glossy": glossy}


def builtin(name: str) -> list[Part]:
    """The parts of a built-in scene by name."""
    if name not in BUILTIN:
        raise LtraceError(f"unknown built-in scene {name!r} (one of {', '.join(BUILTIN)})")
    return BUILTIN[name]()


def normalization(vertices: np.ndarray, up: str) -> np.ndarray:
    """4x4 map from a user mesh's frame to the world frame: ``up`` axis -> +Z, bounding-box centre
    -> origin, farthest vertex at distance ``RADIUS``. Applied as x_world = M @ [x, 1]."""
    rot = np.eye(4)
    if up == "y":
        rot[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]                 # +Y -> +Z, +Z -> -Y
    elif up != "z":
        raise LtraceError(f"--mesh-up must be y or z, got {up!r}")
    v = vertices @ rot[:3, :3].T
    center = 0.5 * (v.min(0) + v.max(0))
    r = float(np.linalg.norm(v - center, axis=1).max())
    if not np.isfinite(r) or r <= 0:
        raise LtraceError("mesh is degenerate (all vertices at one point)")
    s = RADIUS / r
    m = np.diag([s, s, s, 1.0])
    m[:3, 3] = -s * center
    return m @ rot


def user_mesh(path: Path, up: str = "y") -> tuple[list[Part], np.ndarray, bool]:
    """A mesh file as one principled part, normalized into the unit sphere.

    Vertices are welded (UV/normal seams ignored) and simple holes filled. Returns
    (parts, to_world (4, 4), watertight): a mesh that stays open (e.g. the scanned Stanford bunny,
    open at its base) is still rendered, and ``watertight`` = False tells later stages that its
    SDF is only defined through winding numbers.
    """
    mesh = meshes.load_mesh(path)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    trimesh.repair.fill_holes(mesh)
    to_world = normalization(np.asarray(mesh.vertices, float), up)
    mesh.apply_transform(to_world)
    m = mesh if len(mesh.faces) >= 20000 else subdivided(mesh)
    alb = procedural_albedo(m.vertices, np.array([0.70, 0.55, 0.40]), np.array([0.25, 0.35, 0.55]),
                            4.0, seed=60)
    part = Part(Path(path).stem, np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), alb,
                bsdf="principled", roughness=0.4, smooth=True)
    return [part], to_world, bool(mesh.is_watertight)


def gt_mesh(parts: list[Part]) -> trimesh.Trimesh:
    """All parts as one mesh (vertices welded where parts share a boundary)."""
    m = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False) for p in parts])
    m.merge_vertices()
    return m
