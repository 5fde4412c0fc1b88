"""Import Mitsuba 3 with the ``llvm_ad_rgb`` variant (vectorised, JIT-compiled on the CPU).

Importing this module is what makes the reference modules usable: it points Dr.Jit at a
libLLVM >= 16 when ``DRJIT_LIBLLVM_PATH`` is unset (see ``availability``), selects the variant
and quiets Mitsuba's log. A missing extra is a SettingsError naming the install step.
"""
from __future__ import annotations

import os

from pipeline.errors import SettingsError
from pipeline.optional_extras import INSTALL_HINT, VARIANT, find_libllvm, status

_ok, _why = status()
if not _ok:
    raise SettingsError(f"the path-traced reference is unavailable: {_why}")
if "DRJIT_LIBLLVM_PATH" not in os.environ:
    os.environ["DRJIT_LIBLLVM_PATH"] = find_libllvm() or ""

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

try:
    mi.set_variant(VARIANT)
except (ImportError, AttributeError) as exc:
    raise SettingsError(f"mitsuba variant {VARIANT} unavailable ({exc}); {INSTALL_HINT}") from None
mi.set_log_level(mi.LogLevel.Warn)

__all__ = ["dr", "mi"]
