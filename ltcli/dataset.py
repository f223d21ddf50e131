"""Reading a ``dataset`` artifact (written by ``ltrace ingest``; layout in docs/contracts.md).

World frame: normalized (object inside the unit sphere), +Z up for NeRF-style sources;
cameras OpenCV (``ltcli.cameras.Camera``). Images are linear RGB composited on
``Dataset.background``; alpha is the foreground coverage in [0, 1].
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ltcli.cameras import Camera
from ltcli.errors import LtraceError
from ltcli.io import exr
from ltcli.workspace import Artifact

if TYPE_CHECKING:
    from ltcli.workspace import Workspace

GT_KINDS = ("albedo", "normal", "depth")


@dataclass
class View:
    """One view: name, split ("train" | "val" | "test"), camera (normalized frame), and lazy
    access to its images (every getter reads the EXR on each call; nothing is cached)."""

    name: str
    split: str
    camera: Camera
    root: Path = field(repr=False)
    record: dict = field(repr=False)

    def rgba(self) -> np.ndarray:
        """(H,W,4) float32: linear RGB composited on the background, A = coverage."""
        img = exr.read_rgb_exr(self.root / self.record["image"])
        if img.shape[:2] != (self.camera.height, self.camera.width) or img.shape[2] != 4:
            raise LtraceError(f"{self.record['image']}: expected {self.camera.width}x{self.camera.height} RGBA, "
                              f"got shape {img.shape}")
        return img

    def rgb(self) -> np.ndarray:
        """(H,W,3) float32 linear RGB (composited on the dataset background)."""
        return self.rgba()[..., :3]

    def alpha(self) -> np.ndarray:
        """(H,W) float32 foreground coverage in [0, 1]."""
        return self.rgba()[..., 3]

    def gt(self, kind: str) -> np.ndarray | None:
        """Ground truth or None: "albedo" (H,W,3) linear; "normal" (H,W,3) unit world-space
        normals (normalized frame; zero where absent); "depth" (H,W) z-depth in normalized units."""
        if kind not in GT_KINDS:
            raise LtraceError(f"unknown ground-truth kind {kind!r} (one of {', '.join(GT_KINDS)})")
        rel = self.record.get("gt", {}).get(kind)
        if rel is None:
            return None
        img = exr.read_rgb_exr(self.root / rel)
        return img[..., 0] if kind == "depth" else img[..., :3]

    def relit_probes(self) -> list[str]:
        """Names of the probes this view has relit ground truth for."""
        return sorted(self.record.get("gt", {}).get("relit", {}))

    def relit(self, probe: str) -> np.ndarray | None:
        """(H,W,3) linear relit ground truth under ``probe`` (composited like rgb()), or None."""
        rel = self.record.get("gt", {}).get("relit", {}).get(probe)
        return None if rel is None else exr.read_rgb_exr(self.root / rel)[..., :3]


class Dataset:
    """A dataset artifact: views, splits, background, normalization and ground-truth files."""

    def __init__(self, artifact: Artifact | Path | str):
        self.artifact = artifact if isinstance(artifact, Artifact) else Artifact.load(Path(artifact))
        if self.artifact.stage != "dataset":
            raise LtraceError(f"{self.artifact.ref} is not a dataset artifact")
        self.root = self.artifact.path
        try:
            records = json.loads(self.artifact.file("views.json").read_text())
            self.normalization: dict = json.loads(self.artifact.file("normalization.json").read_text())
            self.views = [View(r["name"], r["split"], Camera.from_dict(r["camera"]), self.root, r) for r in records]
        except json.JSONDecodeError as exc:
            raise LtraceError(f"{self.artifact.ref}: unreadable views.json/normalization.json ({exc.msg})") from None
        except (KeyError, TypeError) as exc:
            raise LtraceError(f"{self.artifact.ref}: views.json record lacks {exc}") from None

    @staticmethod
    def from_workspace(ws: "Workspace", spec: str | None = None) -> "Dataset":
        """The dataset named by ``--from`` spec, default the workspace's newest current one."""
        return Dataset(ws.resolve_input("dataset", spec))

    @property
    def params(self) -> dict:
        return self.artifact.params

    @property
    def metrics(self) -> dict:
        return self.artifact.metrics

    def split(self, name: str) -> list[View]:
        """The views of one split ("train", "val", "test"), in stored order."""
        if name not in ("train", "val", "test"):
            raise LtraceError(f"unknown split {name!r} (train, val or test)")
        return [v for v in self.views if v.split == name]

    def view(self, name: str) -> View:
        """The view called ``name``."""
        for v in self.views:
            if v.name == name:
                return v
        raise LtraceError(f"{self.artifact.ref}: no view named {name!r}")

    @property
    def background(self) -> np.ndarray:
        """(3,) float32 linear background colour the images are composited on."""
        return np.full(3, 1.0 if self.params["background"] == "white" else 0.0, np.float32)

    def _gt_file(self, rel: str) -> Path | None:
        p = self.root / rel
        return p if p.is_file() else None

    @property
    def gt_mesh_path(self) -> Path | None:
        """Ground-truth mesh (PLY, normalized frame) or None."""
        return self._gt_file("gt/mesh.ply")

    @property
    def gt_light_path(self) -> Path | None:
        """Ground-truth light on the light grid (lat-long EXR, e.g. 16x32, linear,
        ``ltcli.lights`` convention) or None."""
        return self._gt_file("gt/light.exr")

    @property
    def gt_probe_path(self) -> Path | None:
        """Ground-truth training probe at full resolution (lat-long EXR, linear) or None."""
        return self._gt_file("gt/probe.exr")

    @property
    def gt_material_path(self) -> Path | None:
        """Ground-truth material description (JSON, as the synthetic renderer wrote it) or None."""
        return self._gt_file("gt/material.json")
