"""``stages/visibility.py`` end to end on a tiny NeRFactor-layout sphere dataset: the artifact
layout of docs/contracts.md, visibility against the analytic truth (a lone convex sphere sees
every front-facing texel), the three methods, cache hits, shards and one-line errors."""

import numpy as np
import pytest

from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.lights import LightGrid
from ltcli.workspace import Workspace
from stages import ingest, visibility
from test_readers import make_nerfactor

LIGHTS = "8x16"


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    root = tmp_path_factory.mktemp("vis")
    w = Workspace(root / "ws")
    ingest.run(w, {"path": str(make_nerfactor(root / "src", {"train": 2, "val": 1, "test": 1}))})
    return w


def _view(art, name):
    geo, _ = exr.read_exr(art.path / "views" / name / "geometry.exr")
    vis, attrs = exr.read_exr(art.path / "views" / name / "vis.exr")
    return geo, vis, attrs


@pytest.mark.parametrize("method", ["ltrace", "mesh", "volume"])
def test_sphere_sees_every_front_facing_texel(ws, method):
    views = "train_000" if method == "volume" else "train"
    art = visibility.run(ws, {"method": method, "views": views, "lights": LIGHTS, "grid_res": 64})
    grid = LightGrid.parse(LIGHTS)
    assert art.metrics["views"] == (1 if method == "volume" else 2) and art.metrics["rays"] > 0
    assert art.metrics["method"] == method
    for name in ("train_000", "train_001")[: art.metrics["views"]]:
        geo, vis, attrs = _view(art, name)
        assert attrs["ltrace.light_h"] == 8 and attrs["ltrace.light_w"] == 16 and attrs["ltrace.method"] == method
        assert "latlong" in attrs["ltrace.convention"]
        names = exr.texel_channel_names(grid.n)
        assert list(vis) == names or sorted(vis) == names
        hit = geo["hit"] > 0.5
        assert 20 < hit.sum() < hit.size
        n = np.stack([geo[f"N.{a}"] for a in "xyz"], -1)[hit]
        p = np.stack([geo[f"P.{a}"] for a in "xyz"], -1)[hit]
        assert np.abs(np.linalg.norm(p, axis=1) - 1.0).max() < 0.02  # normalized sphere: radius 1
        v = np.stack([vis[c][hit] for c in names], -1)
        assert np.isfinite(v).all() and v.min() >= 0 and v.max() <= 1
        front = (n @ grid.directions.T) > 0.02
        back = (n @ grid.directions.T) <= 0
        assert (v[back] == 0).all()
        assert (v[front] > 0.5).mean() > 0.995, (method, (v[front] > 0.5).mean())
        for f in ("mean_vis.exr", "mean_vis.png", "iters.exr", "iters.png", "geometry.png", "vis.png"):
            assert (art.path / "views" / name / f).is_file()


def test_cache_hit_shards_and_bad_input(ws):
    a = visibility.run(ws, {"views": "val,test", "lights": LIGHTS, "grid_res": 64, "iters": 10})
    b = visibility.run(ws, {"views": "val,test", "lights": LIGHTS, "grid_res": 64, "iters": 10})
    assert a.path == b.path
    s1 = visibility.run(ws, {"views": "val,test", "lights": LIGHTS, "grid_res": 64, "iters": 10, "shard": "1/2"})
    assert sorted(p.name for p in (s1.path / "views").iterdir()) == ["test_000"]
    before = len(ws.versions("visibility"))
    for bad in ({"method": "rays"}, {"shard": "2/2"}, {"lights": "16"}, {"relax": 3.0}, {"views": "nope"},
                {"rule": "strict"}):
        with pytest.raises(LtraceError):
            visibility.run(ws, {"lights": LIGHTS, **bad})
    assert len(ws.versions("visibility")) == before
