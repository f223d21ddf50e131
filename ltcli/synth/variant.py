"""Choose Mitsuba 3's variant once per process: ``llvm_ad_rgb`` when it provably works, else ``scalar_rgb``.

With libLLVM < 17 (the machine image ships 14 and 15) Dr.Jit's LLVM backend *aborts the whole
process* (SIGABRT) on its first min/max kernel, which no ``try`` can catch. So the llvm variant
is first exercised in a child process (a tiny render with a min/max kernel); only if that child
exits cleanly does this process use it. ``mi.set_variant`` is process-global: every ltcli module
that renders calls :func:`mitsuba` and gets the one variant chosen here.

``LTRACE_MI_VARIANT`` (``scalar_rgb`` / ``llvm_ad_rgb``) forces a variant (benchmarks use it);
forcing llvm still requires the probe to pass.
"""

from __future__ import annotations

import functools
import glob
import os
import subprocess
import sys
from types import ModuleType

from ltcli.errors import LtraceError

VARIANTS = ("llvm_ad_rgb", "scalar_rgb")

#: Where Debian/Ubuntu put libLLVM; newest first. Dr.Jit's llvm backend needs >= 17.
_LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM.so.{v}*", "/usr/lib/x86_64-linux-gnu/libLLVM-{v}.so*",
               "/usr/lib/llvm-{v}/lib/libLLVM*.so*", "/usr/lib64/libLLVM*{v}*.so*")

_PROBE = """
import mitsuba as mi, drjit as dr
mi.set_variant('llvm_ad_rgb')
x = dr.minimum(mi.Float([1.0, 2.0, 3.0]), mi.Float([2.0, 1.0, 0.5]))
scene = mi.load_dict({'type': 'scene', 'i': {'type': 'path'}, 's': {'type': 'sphere'}, 'e': {'type': 'constant'}})
img = mi.render(scene, sensor=mi.load_dict({'type': 'perspective', 'film': {'type': 'hdrfilm', 'width': 4,
                'height': 4}, 'sampler': {'type': 'independent', 'sample_count': 2}}))
assert dr.all(x == mi.Float([1.0, 1.0, 0.5])) and img.shape[0] == 4
print('ok')
"""


def find_libllvm() -> str | None:
    """Path of the newest libLLVM >= 17 on this machine, or ``$DRJIT_LIBLLVM_PATH`` when set."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env
    for v in range(25, 16, -1):
        for pattern in _LLVM_GLOBS:
            hits = sorted(glob.glob(pattern.format(v=v)))
            if hits:
                return hits[0]
    return None


@functools.lru_cache(maxsize=1)
def llvm_works() -> bool:
    """True when ``llvm_ad_rgb`` renders in a child process without crashing (result cached)."""
    lib = find_libllvm()
    if lib is None:
        return False
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=lib)
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return False
    if out.returncode == 0 and out.stdout.strip().endswith("ok"):
        os.environ["DRJIT_LIBLLVM_PATH"] = lib
        return True
    return False


@functools.lru_cache(maxsize=1)
def chosen_variant() -> str:
    """The variant this process renders with (decided once)."""
    forced = os.environ.get("LTRACE_MI_VARIANT")
    if forced:
        if forced not in VARIANTS:
            raise LtraceError(f"LTRACE_MI_VARIANT must be one of {', '.join(VARIANTS)}; got {forced!r}")
        if forced == "llvm_ad_rgb" and not llvm_works():
            raise LtraceError("LTRACE_MI_VARIANT=llvm_ad_rgb but Mitsuba's llvm variant does not work here "
                              "(needs libLLVM >= 17: `make llvm`)")
        return forced
    return "llvm_ad_rgb" if llvm_works() else "scalar_rgb"


def mitsuba() -> ModuleType:
    """The ``mitsuba`` module with :func:`chosen_variant` set (switching back if someone changed it)."""
    variant = chosen_variant()
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
