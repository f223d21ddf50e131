"""``--brdf auto`` on built-in scenes rendered by Mitsuba (tiny: 8 train views, 32 px, 16 spp, direct
light, exact Embree visibility on the ground-truth mesh): the matte scene (blocks as an oracle:
Lambertian parts) keeps ``lambert``; the glossy scene (principled, roughness 0.05-0.25) needs a
specular model. Independent truth: the scenes' materials (gt/material.json). Measured at 150 x 512:
blocks lambert 1.96e-3 vs ggx 1.92e-3 (keep lambert); glossy lambert 9.1e-3, ggx 7.4e-3 (take),
latent 8.2e-3 (keep ggx)."""

import json

import pytest

from ltcli.synth import ensure_builtin
from ltcli.workspace import Workspace
from stages import factorize, ingest, visibility
from single_thread import one_thread  # noqa: F401  (fixture)

pytestmark = [pytest.mark.usefixtures("one_thread"), pytest.mark.slow]


@pytest.mark.parametrize("scene,oracle,specular", [("blocks", True, False), ("glossy", False, True)])
def test_auto_on_builtin_scenes(scene, oracle, specular, tmp_path, monkeypatch):
    monkeypatch.setenv("LTRACE_CACHE", str(tmp_path / "cache"))
    folder = ensure_builtin(scene, views=8, eval_views=1, res=32, spp=16, direct_only=True, olat=0, oracle=oracle,
                            progress=False)
    bsdfs = {p["bsdf"] for p in json.loads((folder / "gt" / "material.json").read_text())["parts"]}
    assert bsdfs == ({"principled"} if specular else {"diffuse"})
    ws = Workspace(tmp_path / "ws")
    ingest.run(ws, {"path": str(folder)})
    visibility.run(ws, {"method": "mesh", "sdf": "gt-mesh", "views": "all"})
    art = factorize.run(ws, {"brdf": "auto", "iters": 100, "rays": 256})
    report = art.metrics["auto"]
    assert (report["chosen"] != "lambert") == specular, report
    assert art.metrics["brdf_model"] == report["chosen"]
