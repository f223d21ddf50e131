"""Render parts with Mitsuba 3: radiance + alpha, and the albedo / shading-normal / position AOVs.

Conventions of every returned image: float32, (res, res, C), row 0 at the top, linear RGB
(Rec.709), values premultiplied by pixel coverage (Mitsuba's film; box reconstruction filter, so
a pixel's value is the mean over its own square). The AOVs come from their own pass at
``min(spp, AOV_SPP)`` samples (Mitsuba's AOV film is slow on the scalar variant) with their own
coverage ``aov_alpha``. Samples come from Mitsuba's low-discrepancy sampler (``ldsampler``: spp
must be a power of 4), whose stratified pixel positions make the coverage (alpha) converge much
faster than independent samples. Emitters are hidden from camera rays
(``hide_emitters``): the background is 0 and alpha is the object's coverage. Probes are
lat-long in the ``ltcli.lights`` convention and reach Mitsuba's ``envmap`` through
``MITSUBA_ENVMAP_TO_WORLD``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ltcli.lights import MITSUBA_ENVMAP_TO_WORLD
from ltcli.synth.geometry import Part
from ltcli.synth.variant import mitsuba
from ltcli.synth.views import View

DEFAULT_MAX_DEPTH = 5      # global illumination: 4 bounces
DIRECT_MAX_DEPTH = 2       # direct light only
AOV_SPP = 16


@dataclass
class Frame:
    """One rendered view. rgb (H, W, 3), alpha (H, W); AOVs (None when not asked for):
    albedo (H, W, 3) linear, normal (H, W, 3) world shading normal, position (H, W, 3) world,
    all premultiplied by aov_alpha (H, W), the coverage of the AOV pass's samples."""

    rgb: np.ndarray
    alpha: np.ndarray
    aov_alpha: np.ndarray | None = None
    albedo: np.ndarray | None = None
    normal: np.ndarray | None = None
    position: np.ndarray | None = None


def _bsdf_dict(part: Part) -> dict:
    albedo = {"type": "mesh_attribute", "name": "vertex_color"}
    if part.bsdf == "principled":
        return {"type": "principled", "base_color": albedo, "roughness": part.roughness,
                "specular": part.specular}
    if part.bsdf == "diffuse":
        return {"type": "diffuse", "reflectance": albedo}
    raise ValueError(f"unknown bsdf {part.bsdf!r}")


def _mesh(part: Part):
    """A Mitsuba mesh holding the part's geometry and per-vertex albedo (attribute vertex_color)."""
    mi = mitsuba()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(_bsdf_dict(part))
    mesh = mi.Mesh(part.name, len(part.vertices), len(part.faces), has_vertex_normals=part.smooth,
                   props=props)
    params = mi.traverse(mesh)
    float_buf = type(params["vertex_positions"])
    params["vertex_positions"] = float_buf(np.ascontiguousarray(part.vertices, np.float32).ravel())
    params["faces"] = type(params["faces"])(np.ascontiguousarray(part.faces, np.uint32).ravel())
    params.update()
    if part.smooth:
        mesh.recompute_vertex_normals()
    mesh.add_attribute("vertex_color", 3, float_buf(np.ascontiguousarray(part.albedo, np.float32).ravel()))
    return mesh


class Renderer:
    """Renders one set of parts under any number of probes and cameras.

    ``max_depth``: Mitsuba path length (2 = direct light only, 5 = default global illumination).
    Meshes are built once; a scene (with its BVH and envmap sampling tables) is rebuilt only when
    the probe changes, so render all views of one probe together.
    """

    def __init__(self, parts: list[Part], *, spp: int, max_depth: int = DEFAULT_MAX_DEPTH):
        self.mi = mitsuba()
        self.spp = int(spp)
        self.max_depth = int(max_depth)
        self._meshes = {f"part{i}_{p.name}": _mesh(p) for i, p in enumerate(parts)}
        self._probe_key: int | None = None
        self._scene = None
        path = {"type": "path", "max_depth": self.max_depth, "hide_emitters": True}
        self._path = self.mi.load_dict(path)
        # the inner integrator only supplies the coverage (alpha) of the AOV samples
        coverage = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0, "hide_emitters": True}
        self._aov = self.mi.load_dict({"type": "aov", "aovs": "albedo:albedo,nn:sh_normal,pp:position",
                                       "inner": coverage})
        names = list(self._aov.aov_names())
        if names[3] != "inner.A" or names[4:7] != ["albedo.R", "albedo.G", "albedo.B"]:
            raise RuntimeError(f"unexpected Mitsuba AOV channel layout {names}")

    def _scene_for(self, probe: np.ndarray):
        if self._probe_key != id(probe) or self._scene is None:
            mi = self.mi
            env = {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(probe, np.float32)),
                   "to_world": mi.ScalarTransform4f(MITSUBA_ENVMAP_TO_WORLD.tolist())}
            self._scene = mi.load_dict({"type": "scene", "env": env, **self._meshes})
            self._probe_key = id(probe)
        return self._scene

    def _sensor(self, view: View, spp: int):
        mi = self.mi
        return mi.load_dict({
            "type": "perspective", "fov": float(np.degrees(view.fov_x)), "fov_axis": "x",
            "near_clip": 0.01, "far_clip": 100.0,
            "to_world": mi.ScalarTransform4f(view.mitsuba_to_world().tolist()),
            "film": {"type": "hdrfilm", "width": view.res, "height": view.res, "pixel_format": "rgba",
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "ldsampler", "sample_count": spp},
        })

    def render(self, view: View, probe: np.ndarray, *, aovs: bool = False, seed: int = 0) -> Frame:
        """Render ``view`` lit by ``probe`` (lat-long (H, W, 3) linear); with ``aovs`` also the
        albedo, normal and position AOVs (their own pass, see the module docstring)."""
        mi = self.mi
        scene = self._scene_for(probe)
        img = np.array(mi.render(scene, sensor=self._sensor(view, self.spp), integrator=self._path, seed=seed),
                       dtype=np.float32)
        frame = Frame(rgb=img[..., 0:3], alpha=img[..., 3])
        if aovs:
            a = np.array(mi.render(scene, sensor=self._sensor(view, min(self.spp, AOV_SPP)), integrator=self._aov,
                                   seed=seed + 1), dtype=np.float32)
            frame.aov_alpha, frame.albedo, frame.normal, frame.position = a[..., 3], a[..., 4:7], a[..., 7:10], a[..., 10:13]
        return frame
