"""Numeric limits of the user-facing settings, named once, and the one check that enforces them.

Every command flag, settings file and stage dataclass that takes one of these values checks it
here, so ``--bands 9`` on the command line, ``{"force": {"bands": 9}}`` in a settings file and
``TransferSettings(bands=9)`` accept and refuse the same values with the same message.
"""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import SettingsError


@dataclass(frozen=True)
class Limit:
    """An inclusive integer range and why it is there."""

    lo: int
    hi: int
    why: str


LIMITS: dict[str, Limit] = {
    # the kernels' SH recurrence and the sky projection (renderer.sky_sh.SKY_BANDS) go to 10 bands
    "bands": Limit(1, 10, "SH bands of the transfer (coefficients = bands^2)"),
    "samples": Limit(1, 1 << 20, "rays per transfer point"),
    # each bounce re-gathers from every point; past a few the leaves' albedo (< 0.3) makes the
    # contribution invisible, 16 is a hard stop for absurd values
    "bounces": Limit(0, 16, "interreflection bounces"),
    # covered points per leaf vertex they replace (pipeline/transfer/covered.py): each face keeps
    # at most covered.MAX_PER_FACE, so past 16 nothing changes
    "covered_density": Limit(1, 16, "covered transfer points per fitted leaf vertex"),
    # path-traced reference (renderer/pathtrace): samples per pixel of one render, scattering
    # events per path (leaf albedo < 0.3: past a dozen nothing is left)
    "spp": Limit(1, 1 << 16, "path-traced samples per pixel"),
    "path_depth": Limit(1, 64, "scattering events per path-traced path"),
    # the renderer's relief shadow march (RenderSettings.relief_shadow_steps): fine steps a
    # level-0 atlas texel; a 2048² map over one plant magnifies its atlas ~5x, 16 covers 4096²
    "relief_shadow_steps": Limit(1, 16, "shadow-pass march steps a relief texel"),
}


def check_int(name: str, value, label: str | None = None) -> int:
    """``value`` as an int if it is an integer (not a bool) inside ``LIMITS[name]``; else a
    ``SettingsError`` naming ``label`` (default: the limit's name) and the range."""
    lim = LIMITS[name]
    label = label or name
    if isinstance(value, bool) or not isinstance(value, int) or not lim.lo <= value <= lim.hi:
        raise SettingsError(f"{label} must be an integer in {lim.lo}..{lim.hi} ({lim.why}), got {value!r}")
    return value
