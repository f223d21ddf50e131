"""Ground-truth synthetic datasets rendered with Mitsuba 3 (``ltrace synth``, ``builtin:NAME``).

Modules: ``variant`` (llvm/scalar choice, once per process), ``geometry`` (parts, voxel mesher,
procedural albedo), ``scenes`` (built-in scenes, user meshes), ``sky`` (procedural sky, OLAT
probes), ``views`` (cameras), ``render`` (Mitsuba), ``writer`` (the NeRFactor-layout folder),
``cache`` (``ensure_builtin``), ``bench`` (``ltrace bench synth``).
"""

from ltcli.synth.cache import ensure_builtin
from ltcli.synth.writer import SynthOptions, synthesize

__all__ = ["ensure_builtin", "synthesize", "SynthOptions"]
