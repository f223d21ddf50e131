"""Meshes through trimesh: load/save round trip, scenes flattened, bad files."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from ltcli.errors import LtraceError
from ltcli.io import meshes
from ltcli.paths import data_root

DATA = data_root()
BUNNY = DATA / "meshes" / "stanford-bunny.obj"


@pytest.mark.parametrize("ext", [".ply", ".obj", ".glb"])
def test_save_load_roundtrip(tmp_path: Path, ext: str):
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.7)
    p = tmp_path / f"s{ext}"
    meshes.save_mesh(p, m)
    back = meshes.load_mesh(p)
    assert isinstance(back, trimesh.Trimesh)
    assert back.faces.shape == m.faces.shape
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(m.vertices, axis=0), atol=1e-6)
    assert back.area == pytest.approx(m.area, rel=1e-6)


def test_scene_is_flattened_with_transforms(tmp_path: Path):
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a")
    scene.add_geometry(b, node_name="b", transform=trimesh.transformations.translation_matrix([3, 0, 0]))
    p = tmp_path / "scene.glb"
    scene.export(str(p))
    m = meshes.load_mesh(p)
    assert isinstance(m, trimesh.Trimesh) and len(m.faces) == 24
    assert np.allclose(m.bounds, [[-0.5, -0.5, -0.5], [3.5, 0.5, 0.5]])


def test_bad_mesh_files(tmp_path: Path):
    with pytest.raises(LtraceError, match="not found"):
        meshes.load_mesh(tmp_path / "none.ply")
    obj = tmp_path / "bad.obj"
    obj.write_text("v 1 2\nf 1 2 3\ngarbage\n")
    ply = tmp_path / "bad.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nend_header\n" + b"\0" * 10)
    glb = tmp_path / "bad.glb"
    glb.write_bytes(b"glTF" + b"\x01" * 30)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    for p in (obj, ply, glb, empty):
        with pytest.raises(LtraceError, match=p.name) as e:
            meshes.load_mesh(p)
        assert "\n" not in str(e.value)
    (tmp_path / "x.png").write_bytes(b"x")
    with pytest.raises(LtraceError, match="extension"):
        meshes.load_mesh(tmp_path / "x.png")
    with pytest.raises(LtraceError, match="extension"):
        meshes.save_mesh(tmp_path / "x.fbx", trimesh.creation.box())


@pytest.mark.data
@pytest.mark.skipif(not BUNNY.is_file(), reason="no ../shared/data meshes")
def test_real_bunny():
    m = meshes.load_mesh(BUNNY)
    # Parse the OBJ by hand: every face kept; the vertices are the referenced ones (the file
    # also lists 1,113 unreferenced vertices, which trimesh drops), coordinates unchanged.
    verts, faces = [], []
    for ln in BUNNY.open():
        if ln.startswith("v "):
            verts.append([float(t) for t in ln.split()[1:4]])
        elif ln.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in ln.split()[1:4]])
    verts, faces = np.array(verts), np.array(faces)
    assert len(m.faces) == len(faces)
    used = np.unique(faces)
    assert len(m.vertices) == len(used)
    assert np.allclose(np.sort(m.vertices, axis=0), np.sort(verts[used], axis=0))
    assert m.area == pytest.approx(trimesh.Trimesh(verts, faces, process=False).area, rel=1e-9)
