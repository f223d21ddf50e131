"""Triangle meshes (OBJ, PLY, GLB/GLTF, STL, OFF) through trimesh.

``load_mesh`` always returns ONE ``trimesh.Trimesh``: a scene (GLB, multi-object OBJ) is
flattened with each node's transform applied. Vertices are kept as stored (``process=False``:
no merging or reordering), in the file's own units and frame (the dataset normalization is
applied elsewhere). Missing, garbled or empty files raise a one-line ``LtraceError``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from ltcli.errors import LtraceError
from ltcli.io import images

MESH_EXTENSIONS = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")


def load_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Load a mesh file as a single Trimesh (scenes flattened, transforms applied)."""
    p = Path(path)
    if not p.is_file():
        raise LtraceError(f"mesh not found: {p}")
    if p.suffix.lower() not in MESH_EXTENSIONS:
        raise LtraceError(f"mesh {p}: unsupported extension {p.suffix!r} ({', '.join(MESH_EXTENSIONS)})")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on garbled input (IndexError, ValueError, ...)
        raise LtraceError(f"cannot read mesh {p} (garbled?): {type(e).__name__}: "
                          f"{images.one_line(str(e))}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise LtraceError(f"mesh {p} has no triangles")
    if not np.isfinite(mesh.vertices).all():
        raise LtraceError(f"mesh {p} has NaN or inf vertex coordinates")
    return mesh


def save_mesh(path: str | os.PathLike, mesh: trimesh.Trimesh) -> None:
    """Write a mesh by extension (atomic: temporary file beside ``path``, then rename)."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise LtraceError(f"cannot write {p}: unsupported mesh extension {ext!r} ({', '.join(MESH_EXTENSIONS)})")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise LtraceError(f"cannot write {p}: expected a non-empty trimesh.Trimesh")
    with images.atomic_path(p) as tmp:
        mesh.export(str(tmp), file_type=ext[1:])
