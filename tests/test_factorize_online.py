"""``--visibility-online``: visibility recomputed per batch from the visibility artifact's SDF.

Scene: the reader tests' NeRFactor sphere folder with its ground-truth mesh replaced by the
sphere over a plate, so the plate lies in the sphere's shadow for the upper texels and the
sphere's underside sees the plate. Independent truths: the stored maps of the visibility stage
(same points, same tracer) and Embree on the ground-truth mesh."""

import numpy as np
import pytest
import trimesh

from ltcli.dataset import Dataset
from ltcli.factorize.inputs import load_view, visibility_views
from ltcli.lights import LightGrid
from ltcli.tracing.mesh import MeshCaster, mesh_visibility
from ltcli.workspace import Workspace
from stages import factorize, ingest, visibility
from test_readers import SPHERE_C, SPHERE_R, make_nerfactor
from single_thread import one_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

LIGHTS = "8x16"
GRID = LightGrid.parse(LIGHTS)


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("online")
    src = make_nerfactor(root / "src", {"train": 2, "val": 1, "test": 0})
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_R)
    sphere.apply_translation(SPHERE_C)
    plate = trimesh.creation.box([1.8, 1.8, 0.08], trimesh.transformations.translation_matrix(
        SPHERE_C + np.array([0.0, 0.0, -SPHERE_R - 0.1])))
    trimesh.util.concatenate([sphere, plate]).export(src / "gt" / "mesh.ply")
    w = Workspace(root / "ws")
    ingest.run(w, {"path": str(src)})
    visibility.run(w, {"method": "ltrace", "sdf": "gt-mesh", "lights": LIGHTS, "grid_res": 96})
    return w


def _views(ws):
    ds = Dataset(ws.resolve_input("dataset"))
    vis_art = ws.resolve_input("visibility")
    return ds, vis_art, [load_view(ds, vis_art.path, n, GRID, i)[0] for i, n in enumerate(visibility_views(vis_art.path))]


def _embree(caster, s):
    """Exact visibility on the mesh from the samples' points, offset 0.02 along the normal (the
    points lie on the 96^3 grid SDF's zero level, up to ~0.01 off the mesh)."""
    return mesh_visibility(caster, s.points.numpy(), s.normals.numpy(), GRID.directions.astype(np.float32),
                           offset=0.02).vis


def test_online_ltrace_reproduces_the_stored_maps_and_embree(ws):
    ds, vis_art, views = _views(ws)
    online = factorize.online_visibility(ws, ds, vis_art, "ltrace", GRID, {})
    caster = MeshCaster(trimesh.load(ds.gt_mesh_path, force="mesh"))
    front_total, occluded, agree_embree = 0, 0, 0
    for s in views:
        v = online(s.points, s.normals).numpy()
        stored = s.visibility().numpy()
        # the same decisions as the artifact's maps on the same points (normals re-normalized on read)
        assert (v == stored).mean() > 0.999
        cos = s.normals.numpy() @ GRID.directions.T
        front = cos > 0.1       # the grid SDF's points and normals are not the mesh's: skip grazing pairs
        truth = _embree(caster, s)
        front_total += int(front.sum())
        occluded += int((front & (truth == 0)).sum())
        agree_embree += int(((v > 0.5) == (truth > 0))[front].sum())
        assert (v[cos <= 0] == 0).all()
    assert occluded > 0.05 * front_total          # the plate and the sphere really shadow each other
    assert agree_embree / front_total > 0.97
    assert online.calls == len(views) and online.seconds > 0


def test_online_volume_agrees_with_embree(ws):
    ds, vis_art, views = _views(ws)
    online = factorize.online_visibility(ws, ds, vis_art, "volume", GRID, {})
    caster = MeshCaster(trimesh.load(ds.gt_mesh_path, force="mesh"))
    s = views[0].subset(np.arange(0, len(views[0]), 4))
    v = online(s.points, s.normals).numpy()
    cos = s.normals.numpy() @ GRID.directions.T
    assert ((v > 0.5) == (_embree(caster, s) > 0))[cos > 0.1].mean() > 0.93
    assert ((v >= 0) & (v <= 1)).all() and (v[cos <= 0] == 0).all()


def test_stage_trains_with_online_visibility(ws):
    art = factorize.run(ws, {"brdf": "lambert", "iters": 4, "rays": 64, "visibility_online": "ltrace"})
    m = art.metrics
    assert m["visibility_online"] == "ltrace" and art.params["visibility_online"] == "ltrace"
    assert m["online_vis_s"] > 0 and 0 < m["online_vis_s_per_iter"] <= m["online_vis_s"]
    with pytest.raises(Exception, match="--visibility-online"):
        factorize.run(ws, {"visibility_online": "mesh"})
