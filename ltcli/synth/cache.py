"""Built-in scenes synthesized once into a cache folder (``ltrace ingest builtin:NAME``)."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from ltcli.synth.writer import DEFAULT_SPP, FORMAT_VERSION, SynthOptions, synthesize


def cache_root() -> Path:
    """``$LTRACE_CACHE/builtin`` (default ``~/.cache/ltrace/builtin``)."""
    base = os.environ.get("LTRACE_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "ltrace") / "builtin"


def builtin_options(name: str, *, views: int = 100, eval_views: int = 8, res: int = 128, spp: int = DEFAULT_SPP,
                    seed: int = 0, test_probes: str | os.PathLike | None = None, direct_only: bool = False,
                    olat: int = 4, oracle: bool = False) -> SynthOptions:
    """The SynthOptions of a built-in scene (the training probe is the procedural sky)."""
    return SynthOptions(scene=name, views=views, eval_views=eval_views, res=res, spp=spp, seed=seed,
                        test_probes=None if test_probes is None else str(Path(test_probes).resolve()),
                        direct_only=direct_only, olat=olat, oracle=oracle)


def _code_digest() -> str:
    """sha256 of the modules that decide what a dataset contains (a code change re-renders)."""
    h = hashlib.sha256()
    for name in ("geometry", "scenes", "sky", "views", "render", "writer"):
        h.update((Path(__file__).parent / f"{name}.py").read_bytes())
    return h.hexdigest()


def cache_key(options: SynthOptions) -> str:
    """16 hex digits of sha256 over the options, the dataset format version and the rendering
    code (a different variant renders the same scene, so it is not part of the key)."""
    blob = json.dumps({"options": asdict(options), "format": FORMAT_VERSION, "code": _code_digest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def ensure_builtin(name: str, *, views: int = 100, eval_views: int = 8, res: int = 128, spp: int = DEFAULT_SPP,
                   seed: int = 0, test_probes: str | os.PathLike | None = None, direct_only: bool = False,
                   olat: int = 4, oracle: bool = False, progress: bool = True) -> Path:
    """Folder of the synthesized built-in scene ``name``, rendered now unless a complete one with
    the same options is cached (complete = its ``synth.json`` exists; folders appear atomically)."""
    options = builtin_options(name, views=views, eval_views=eval_views, res=res, spp=spp, seed=seed,
                              test_probes=test_probes, direct_only=direct_only, olat=olat, oracle=oracle)
    folder = cache_root() / f"{name}-{cache_key(options)}"
    if (folder / "synth.json").is_file():
        return folder
    return synthesize(folder, options, force=True, progress=progress)
