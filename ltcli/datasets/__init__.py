"""Dataset readers, one module per source format, and detection by folder contents.

``read_source(path, fmt=None, seed=0) -> SourceScene`` lists a folder's views and cameras
(no pixels are decoded); ``ltcli.datasets.load`` loads the pixels and ``normalize`` puts the
scene in the unit sphere.
"""

from __future__ import annotations

from pathlib import Path

from ltcli.datasets import blender, dtu, nerfactor, ngp
from ltcli.datasets.source import SourceScene, SourceView
from ltcli.errors import LtraceError

#: Format name -> reader module, in detection priority order.
READERS = {"nerfactor": nerfactor, "blender": blender, "dtu": dtu, "ngp": ngp}
FORMAT_HELP = "nerfactor (view folders), blender (transforms_*.json), dtu (cameras_sphere.npz), ngp (transforms.json)"

__all__ = ["READERS", "SourceScene", "SourceView", "detect_format", "read_source"]


def detect_format(root: Path) -> str:
    """The first format whose marker files are in ``root``; LtraceError when none is."""
    root = Path(root)
    if not root.is_dir():
        raise LtraceError(f"dataset folder {root} does not exist")
    if not any(root.iterdir()):
        raise LtraceError(f"dataset folder {root} is empty")
    for name, mod in READERS.items():
        if mod.detect(root):
            return name
    raise LtraceError(f"unknown dataset format in {root}: expected one of {FORMAT_HELP}")


def read_source(root: Path, fmt: str | None = None, seed: int = 0) -> SourceScene:
    """Read a dataset folder's views with the named reader, or the detected one."""
    root = Path(root).resolve()
    if fmt is None:
        fmt = detect_format(root)
    elif fmt not in READERS:
        raise LtraceError(f"unknown format {fmt!r}: choose one of {', '.join(READERS)}")
    elif not root.is_dir():
        raise LtraceError(f"dataset folder {root} does not exist")
    return READERS[fmt].read(root, seed=seed)
