"""The kernel variant table: every build option of kernels/*.cl in one place (cf. Mitsuba's
mitsuba.conf variants). The options a build gets are formed only here, and the same tuple is the
key of the program cache (pipeline/transfer/backends/opencl_runtime.py), so a variant that splits the cache is one the
kernels read.

VARIANTS: the per-launch choices, each with what it means and where its value comes from.
CONSTANTS: the BVH layout of pipeline/transfer/bvh.py, the same for every build (not a variant).
COMPILER_FLAGS: OpenCL compiler flags of every build.
"""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.transfer.bvh import KERNEL_CONSTANTS


@dataclass(frozen=True)
class Variant:
    """One PB_* define: ``kind`` "int" (-DNAME=value) or "flag" (-DNAME when true); ``default``
    for builds that never trace (the SH basis test kernel)."""

    name: str
    kind: str
    default: int | bool
    doc: str


VARIANTS = (
    Variant("PB_BANDS", "int", 3, "SH bands B (C = B*B coefficients), compile-time so loops unroll: settings.bands"),
    Variant("PB_ALPHA_TEST", "flag", False, "alpha-tested leaf materials present: test texture alpha at hits: scene.any_alpha"),
    Variant("PB_FP64", "flag", False, "the device has cl_khr_fp64: the alpha test takes the hit's barycentrics and texel in double, as the oracle and Embree do: opencl_runtime.has_fp64()"),
    Variant("PB_BACK", "flag", False, "some points cast the -n hemisphere (two-sided or translucent leaves): point flags bit 1"),
    Variant("PB_CHANNELS", "int", 3, "colour channels K of the bounce pass (1 or 3)"),
    Variant("PB_STACK", "int", 8, "traversal stack entries: bvh.traversal_stack_size(tree depth)"),
)
CONSTANTS = dict(KERNEL_CONSTANTS)
COMPILER_FLAGS = ("-cl-mad-enable",)
_BY_NAME = {v.name: v for v in VARIANTS}


def build_options(**values) -> tuple[str, ...]:
    """Build options (also the program-cache key) for one variant: every VARIANTS name may be
    given (others get their default); an unknown name is an error."""
    bad = set(values) - set(_BY_NAME)
    if bad:
        raise ValueError(f"unknown kernel variant option(s): {', '.join(sorted(bad))}")
    opts = []
    for v in VARIANTS:
        val = values.get(v.name, v.default)
        if v.kind == "flag":
            if bool(val):
                opts.append(f"-D{v.name}")
        else:
            opts.append(f"-D{v.name}={int(val)}")
    opts += [f"-D{k}={int(c)}" for k, c in sorted(CONSTANTS.items())]
    return tuple(opts) + COMPILER_FLAGS


def table_markdown() -> str:
    """The table as markdown (docs/transfer.md quotes it)."""
    rows = ["| option | kind | default | meaning and source |", "|---|---|---|---|"]
    rows += [f"| `{v.name}` | {v.kind} | {v.default} | {v.doc} |" for v in VARIANTS]
    rows += [f"| `{k}` | constant | {c} | pipeline/transfer/bvh.py layout |" for k, c in sorted(CONSTANTS.items())]
    return "\n".join(rows)
