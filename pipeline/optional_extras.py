"""Optional extras: whether the path-traced reference (`[reference]`, Mitsuba 3) can run here,
without importing it (for ``doctor`` and renderer/pathtrace/variant.py).

Mitsuba's ``llvm_ad_rgb`` variant JIT-compiles through libLLVM (>= 16: Dr.Jit 1.5 emits
``llvm.minimum`` that LLVM 15's x86 back end cannot select and aborts on). Debian 12:
``apt-get install libllvm19``.
"""
from __future__ import annotations

import glob
import importlib.util
import os
import re

MIN_LLVM = 16
VARIANT = "llvm_ad_rgb"
INSTALL_HINT = 'pip install -e ".[reference]" and a libLLVM >= 16 (Debian: apt-get install libllvm19)'


def find_libllvm() -> str | None:
    """Path of the newest libLLVM >= MIN_LLVM in the usual library folders, or None."""
    best, best_v = None, 0
    for d in ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib",
              *glob.glob("/usr/lib/llvm-*/lib")):
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            m = re.search(r"libLLVM-?(\d+)", os.path.basename(p))
            if m and int(m.group(1)) >= MIN_LLVM and int(m.group(1)) > best_v:
                best, best_v = p, int(m.group(1))
    return best


def status() -> tuple[bool, str]:
    """(available, one line saying what is there or what is missing)."""
    if importlib.util.find_spec("mitsuba") is None:
        return False, f"mitsuba not installed ({INSTALL_HINT})"
    llvm = os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()
    if not llvm:
        return False, f"mitsuba installed but no libLLVM >= {MIN_LLVM} found ({INSTALL_HINT})"
    return True, f"mitsuba {VARIANT}, {os.path.basename(llvm)}"
