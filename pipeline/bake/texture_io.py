"""Atlas texture files with their explicit mip levels (OpenImageIO), and reading them back.

Files written by ``write_atlas(atlas, folder, stem)`` (keys of the returned dict):

* ``color_png``  ``<stem>_color.png``: level 0 only, 8-bit sRGB RGBA, straight alpha -- for generic
  USD viewers (first key, so a viewer-facing writer picks it as the preview).
* ``color``      ``<stem>_color.exr``: every level, half-float RGBA holding the *sRGB-encoded*
  colour (not linear!) with straight alpha (``oiio:UnassociatedAlpha=1``), tiled, written level by
  level ("Create", then "AppendMIPLevel") so readers get our coverage-preserving chain, not one
  regenerated from level 0.
* ``color_back`` / ``color_back_png``: the same for ``Atlas.color_back`` when present.
* ``sh_front`` / ``sh_back``: every level, half-float EXR with K*C channels named ``sh.<k>.<c>``
  (channel k*C + c, k = colour channel, c = SH index l*l+l+m), signed linear values.
* ``sun_front`` / ``sun_back``: ``Atlas.sun``, the SH chain's levels, half-float EXR with channels
  ``normal.x/y/z`` (asset frame), ``ratio.r/g/b`` (translucency tau/rho) and
  ``moment.xx/yy/zz/xy/xz/yz`` (the normals' second moment; files without them read as m m^T).
* ``bounce_front`` / ``bounce_back``: ``Atlas.bounce``, the SH chain from its level 1, K*4
  channels ``bounce.<k>.<c>`` (the interreflected transfer, bands 0-1).
* ``sunvis_front`` / ``sunvis_back``: ``Atlas.sun_visibility`` when baked, the bounce chain's
  levels, SUN_TABLE_DIRECTIONS channels ``vis.<ii>`` (the plant's own sun visibility per direction of
  ``pipeline.bake.sun_table``, index ii two digits); their header's ``plantbake:gain`` holds
  ``Atlas.sun_gain`` (absent in files before it: the table alone).
* ``relief``: ``Atlas.relief`` when baked, every level of the colour's chain, channels
  ``height.front`` / ``height.back`` (metres along the billboard's normal, ``pipeline.bake.relief``).

EXR mip-mapped files always hold a full chain down to 1x1, so the atlas must have one
(``BakeSettings.full_chain``, the default); half floats keep ~3 significant digits, enough for SH
transfer and exact to well under 1/255 for colour in [0, 1]. ``read_atlas`` returns exactly the
written (half-quantised) levels.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.model import (BOUNCE_COEFFS, SH_SCALES, SUN_GAIN_BINS, SUN_MOMENTS, SUN_TABLE_AZIMUTHS, SUN_TABLE_DIRECTIONS, SUN_TABLE_LOWEST,
                            SUN_TABLE_RINGS, Atlas, normal_moments)

SUN_ENCODING = ("half-float OpenEXR, tiled, explicit mip levels (the SH chain's); channels normal.x/y/z "
                "(mean of the unit normals seen, length <= 1, asset frame), ratio.r/g/b (translucency tau/rho), "
                "moment.xx/yy/zz/xy/xz/yz (their second moment E[n n^T])")
BOUNCE_ENCODING = ("half-float OpenEXR, tiled, explicit mip levels (the SH chain from its level 1); "
                   "channels bounce.<k>.<c> = interreflected SH transfer, bands 0-1 (index k*4 + c)")
SUN_VISIBILITY_ENCODING = ("half-float OpenEXR, tiled, explicit mip levels (the bounce chain's); "
                           "channels vis.<ii> = the plant's own sun visibility toward direction ii of "
                           f"{SUN_TABLE_RINGS} elevation rings from {SUN_TABLE_LOWEST:g} degrees x "
                           f"{SUN_TABLE_AZIMUTHS} azimuths (index ring * azimuths + j), then the zenith "
                           "(pipeline/bake/sun_table.py; asset frame, +Y up)")
SH_ENCODING = ("half-float OpenEXR, tiled, explicit mip levels (full chain); channels sh.<k>.<c> = "
               "channel k*C + c, linear SH transfer (signed), filled under empty texels near covered ones")
RELIEF_ENCODING = ("half-float OpenEXR, tiled, explicit mip levels (the colour's); channels height.front / "
                   "height.back = metres above the billboard's plane along its normal (asset frame) of the "
                   "surface seen from that side, push-pull filled under empty texels")
RELIEF_NAMES = ["height.front", "height.back"]  # Atlas.relief's channels
COLOR_ENCODING = "half-float OpenEXR RGBA, sRGB-encoded colour, straight alpha, explicit mip levels"
TILE = 64
# zlib level of the colour PNGs. OIIO's default (6) took 1.33 s for the willow's 4096 x 2048
# atlas and wrote 5.03 MB; level 4 takes 0.56 s for 5.45 MB (levels 1-3: 0.46-0.63 s, 5.9-6.4
# MB). The PNGs are level 0 only and a few % of an asset, so the faster level is the default.
PNG_COMPRESSION = 4


def split_channels(kc: int) -> tuple[int, int]:
    """K*C -> (K, C) with K in {3, 1} and C a square (unambiguous: 3m^2 is never a square)."""
    for k in (3, 1):
        if kc % k == 0:
            c = kc // k
            r = int(round(c ** 0.5))
            if r * r == c:
                return k, c
    raise ValueError(f"{kc} SH channels is not K*C with K in (1, 3) and C a square")


def sh_channel_names(kc: int) -> list[str]:
    k, c = split_channels(kc)
    return [f"sh.{i}.{j}" for i in range(k) for j in range(c)]


SUN_CHANNEL_NAMES = ["normal.x", "normal.y", "normal.z", "ratio.r", "ratio.g", "ratio.b",
                     *(f"moment.{'xyz'[i]}{'xyz'[j]}" for i, j in SUN_MOMENTS)]  # SUN_CHANNELS
SUN_CHANNEL_NAMES_V1 = SUN_CHANNEL_NAMES[:6]  # assets before the moment: read with E[n n^T] = m m^T


SUN_VISIBILITY_NAMES = [f"vis.{i:02d}" for i in range(SUN_TABLE_DIRECTIONS)]  # Atlas.sun_visibility
# the sunvis files' header attribute holding Atlas.sun_gain (SUN_GAIN_BINS floats)
GAIN_ATTRIBUTE = "plantbake:gain"


def bounce_channel_names(n: int) -> list[str]:
    """Names of the ``n`` = K*BOUNCE_COEFFS channels of an Atlas.bounce level."""
    if n not in (BOUNCE_COEFFS, 3 * BOUNCE_COEFFS):
        raise ValueError(f"{n} bounce channels is not K*{BOUNCE_COEFFS} with K in (1, 3)")
    return [f"bounce.{i}.{j}" for i in range(n // BOUNCE_COEFFS) for j in range(BOUNCE_COEFFS)]


def _check_chain(levels: list[np.ndarray], what: str) -> None:
    if not levels:
        raise ValueError(f"{what}: no levels")
    h, w = levels[0].shape[:2]
    for lev, img in enumerate(levels):
        want = (max(1, h >> lev), max(1, w >> lev))
        if img.shape[:2] != want:
            raise ValueError(f"{what}: level {lev} is {img.shape[:2]}, expected {want}")
        if not np.isfinite(img).all():
            raise ValueError(f"{what}: level {lev} has non-finite values")
    if max(levels[-1].shape[:2]) != 1:
        raise ValueError(f"{what}: an EXR mip chain must go down to 1x1 ({len(levels)} levels given)")


def _write_exr_chain(path: Path, levels: list[np.ndarray], names: list[str], attrs: dict) -> None:
    import OpenImageIO as oiio

    def write(target: str):  # own scope: OIIO finishes the file when the ImageOutput is destroyed
        out = oiio.ImageOutput.create("openexr")
        if out is None:
            raise InputError(f"cannot create EXR writer: {oiio.geterror()}", path)
        try:
            for lev, img in enumerate(levels):
                h, w, c = img.shape
                if c != len(names):
                    raise ValueError(f"{path.name}: {c} channels for {len(names)} names")
                spec = oiio.ImageSpec(w, h, c, "half")
                spec.channelnames = tuple(names)
                spec.tile_width = spec.tile_height = TILE
                spec.attribute("textureformat", "Plain Texture")
                spec.attribute("compression", "zip")
                for k, v in attrs.items():
                    if isinstance(v, tuple):  # a float array (the table's gain)
                        spec.attribute(k, oiio.TypeDesc(f"float[{len(v)}]"), v)
                    else:
                        spec.attribute(k, v)
                mode = "Create" if lev == 0 else "AppendMIPLevel"
                if not out.open(target, spec, mode):
                    raise InputError(f"cannot write level {lev}: {out.geterror()}", path)
                if not out.write_image(np.ascontiguousarray(img, np.float16)):
                    raise InputError(f"cannot write level {lev}: {out.geterror()}", path)
            if not out.close():
                raise InputError(f"cannot finish file: {out.geterror()}", path)
        finally:
            del out

    write_via_memory(path, write)


def write_via_memory(path: Path, write) -> None:
    """Run ``write(target)`` (an OpenImageIO writer) into an anonymous in-memory file, then copy
    the bytes to ``path`` atomically (beside it, then renamed).

    Why: OpenEXR's writer threads deadlock when the disk fills up (a write fails inside a worker
    and the caller waits forever). In memory a write cannot fail for lack of disk; the copy is
    plain Python I/O, where a full disk is an ``OSError`` (ENOSPC) like everywhere else. The
    file's bytes live in memory until copied (one texture file at a time). Without
    ``os.memfd_create`` and ``/proc/self/fd`` (not Linux) the file is written in place.
    """
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        if not hasattr(os, "memfd_create") or not os.path.isdir("/proc/self/fd"):
            write(str(tmp))
        else:
            fd = os.memfd_create(f"plantbake-{path.name}")
            with os.fdopen(fd, "rb") as mem:
                write(f"/proc/self/fd/{fd}")
                mem.seek(0)
                with open(tmp, "wb") as dst:
                    shutil.copyfileobj(mem, dst, 1 << 20)
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise InputError("image writer produced no data", path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_png(path: Path, rgba: np.ndarray) -> None:
    import OpenImageIO as oiio

    data = np.round(np.clip(rgba, 0.0, 1.0) * 255.0).astype(np.uint8)

    def write(target: str):
        out = oiio.ImageOutput.create("png")
        try:
            h, w, c = data.shape
            spec = oiio.ImageSpec(w, h, c, "uint8")
            spec.attribute("oiio:UnassociatedAlpha", 1)  # else OIIO treats PNG alpha as premultiplied
            spec.attribute("oiio:ColorSpace", "sRGB")
            spec.attribute("png:compressionLevel", PNG_COMPRESSION)
            if not (out.open(target, spec) and out.write_image(data) and out.close()):
                raise InputError(f"cannot write PNG: {out.geterror()}", path)
        finally:
            del out

    write_via_memory(path, write)


def write_atlas(atlas: Atlas, folder: str | Path, stem: str) -> dict[str, Path]:
    """Write the atlas's files into ``folder`` (created); returns {key: path} (module docstring)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    color_attrs = {
        "oiio:UnassociatedAlpha": 1,
        "oiio:ColorSpace": "sRGB",
        "plantbake:encoding": COLOR_ENCODING,
        "plantbake:coverageThreshold": float(atlas.coverage_threshold),
    }
    colors = [("color", atlas.color)]
    if atlas.color_back is not None:
        colors.append(("color_back", atlas.color_back))
    for key, chain in colors:
        _check_chain(chain, key)
        png = folder / f"{stem}_{key}.png"
        _write_png(png, chain[0])
        paths[f"{key}_png"] = png
    for key, chain in colors:
        exr = folder / f"{stem}_{key}.exr"
        _write_exr_chain(exr, chain, ["R", "G", "B", "A"], color_attrs)
        paths[key] = exr
    for side, chain in enumerate(atlas.sh):
        key = ("sh_front", "sh_back")[side]
        _check_chain(chain, key)
        kc = chain[0].shape[2]
        k, c = split_channels(kc)
        exr = folder / f"{stem}_{key}.exr"
        _write_exr_chain(exr, chain, sh_channel_names(kc), {
            "plantbake:encoding": SH_ENCODING,
            "plantbake:side": side,
            "plantbake:channels": k,
            "plantbake:coefficients": c,
            "plantbake:coverageThreshold": float(atlas.coverage_threshold),
        })
        paths[key] = exr
    for what, chains, enc in (("sun", atlas.sun, SUN_ENCODING), ("bounce", atlas.bounce, BOUNCE_ENCODING)):
        for side, chain in enumerate(chains or []):
            key = (f"{what}_front", f"{what}_back")[side]
            _check_chain(chain, key)
            exr = folder / f"{stem}_{key}.exr"
            names = SUN_CHANNEL_NAMES if what == "sun" else bounce_channel_names(chain[0].shape[2])
            _write_exr_chain(exr, chain, names, {"plantbake:encoding": enc, "plantbake:side": side})
            paths[key] = exr
    for side, chain in enumerate(atlas.sun_visibility or []):
        key = ("sunvis_front", "sunvis_back")[side]
        _check_chain(chain, key)
        exr = folder / f"{stem}_{key}.exr"
        attrs = {"plantbake:encoding": SUN_VISIBILITY_ENCODING, "plantbake:side": side,
                 "plantbake:rings": SUN_TABLE_RINGS, "plantbake:lowest": SUN_TABLE_LOWEST,
                 "plantbake:azimuths": SUN_TABLE_AZIMUTHS}
        if atlas.sun_gain is not None:
            attrs[GAIN_ATTRIBUTE] = tuple(float(x) for x in atlas.sun_gain)
        _write_exr_chain(exr, chain, SUN_VISIBILITY_NAMES, attrs)
        paths[key] = exr
    if atlas.relief is not None:
        _check_chain(atlas.relief, "relief")
        exr = folder / f"{stem}_relief.exr"
        _write_exr_chain(exr, atlas.relief, RELIEF_NAMES, {"plantbake:encoding": RELIEF_ENCODING})
        paths["relief"] = exr
    return paths


def read_levels(path: str | Path) -> tuple[list[np.ndarray], dict]:
    """Every stored mip level of an image file as float32 (H, W, C) arrays, plus level-0 metadata."""
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise InputError("texture file not found", path)
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), cfg)
    if inp is None:
        raise InputError(f"cannot read texture: {oiio.geterror()}", path)
    levels, meta = [], {}
    try:
        lev = 0
        while inp.seek_subimage(0, lev):
            spec = inp.spec()
            if lev == 0:
                meta = {a.name: a.value for a in spec.extra_attribs}
                meta["channelnames"] = list(spec.channelnames)
            img = inp.read_image(0, lev, 0, spec.nchannels, "float")
            if img is None:
                raise InputError(f"cannot read mip level {lev}: {inp.geterror()}", path)
            img = np.asarray(img, np.float32).reshape(spec.height, spec.width, spec.nchannels)
            if not np.isfinite(img).all():
                raise InputError(f"mip level {lev} has non-finite values", path)
            levels.append(img)
            lev += 1
    finally:
        inp.close()
    if not levels:
        raise InputError("texture file holds no image", path)
    return levels, meta


def in_written_order(levels: list[np.ndarray], meta: dict, names: list[str], path: Path) -> list[np.ndarray]:
    """The levels' channels in the order ``names`` was written in. OpenEXR stores channels sorted
    by name, so a file written as sh.0.0 .. sh.0.9, sh.0.10 .. reads back as sh.0.0, sh.0.1,
    sh.0.10, ..: the order is taken from the names, never from the file."""
    got = list(meta.get("channelnames", []))
    if sorted(got) != sorted(names):
        raise InputError(f"channels {got[:4]}... are not the expected {names[:4]}...", path)
    if got == names:
        return levels
    order = np.array([got.index(n) for n in names])
    return [np.ascontiguousarray(lv[..., order]) for lv in levels]


def read_atlas(paths: dict) -> Atlas:
    """Read what ``write_atlas`` wrote (keys ``color``, optional ``color_back``, ``sh_front``,
    optional ``sh_back``, optional ``sun_*`` / ``bounce_*`` / ``sunvis_*`` / ``relief``) back into an Atlas with exactly
    the stored levels."""
    paths = {str(k): Path(v) for k, v in paths.items()}
    if "color" not in paths:
        raise InputError("atlas has no colour texture (key 'color')", next(iter(paths.values()), None))
    color, meta = read_levels(paths["color"])
    if color[0].shape[2] != 4:
        raise InputError(f"colour texture has {color[0].shape[2]} channels, expected RGBA", paths["color"])
    color_back = read_levels(paths["color_back"])[0] if "color_back" in paths else None
    sh = []
    for key in ("sh_front", "sh_back"):
        if key not in paths:
            break
        chain, meta_sh = read_levels(paths[key])
        try:
            names = sh_channel_names(chain[0].shape[2])
        except ValueError as e:
            raise InputError(str(e), paths[key]) from None
        chain = in_written_order(chain, meta_sh, names, paths[key])
        # the SH chain is the colour's from level 0 (full), 1 (half) or 2 (a quarter) on
        drop = len(color) - len(chain)
        if drop not in range(len(SH_SCALES)) or chain[0].shape[:2] != color[drop].shape[:2]:
            raise InputError(f"{key} levels do not match the colour texture's", paths[key])
        sh.append(chain)
    sun, bounce = [], []
    for side, sh_chain in enumerate(sh):
        key, bkey = ("sun_front", "sun_back")[side], ("bounce_front", "bounce_back")[side]
        if key not in paths or bkey not in paths:
            break
        chain, meta_sun = read_levels(paths[key])
        if len(chain) != len(sh_chain) or chain[0].shape[:2] != sh_chain[0].shape[:2]:
            raise InputError(f"{key} levels do not match the SH texture's", paths[key])
        if sorted(meta_sun.get("channelnames", [])) == sorted(SUN_CHANNEL_NAMES_V1):
            chain = [np.concatenate([lv, normal_moments(lv[..., :3])], -1)
                     for lv in in_written_order(chain, meta_sun, SUN_CHANNEL_NAMES_V1, paths[key])]
            sun.append(chain)
        else:
            sun.append(in_written_order(chain, meta_sun, SUN_CHANNEL_NAMES, paths[key]))
        chain, meta_b = read_levels(paths[bkey])
        want = sh_chain[1:] if len(sh_chain) > 1 else sh_chain
        if len(chain) != len(want) or chain[0].shape[:2] != want[0].shape[:2]:
            raise InputError(f"{bkey} levels do not match the SH texture's from its level 1", paths[bkey])
        try:
            names = bounce_channel_names(chain[0].shape[2])
        except ValueError as e:
            raise InputError(str(e), paths[bkey]) from None
        bounce.append(in_written_order(chain, meta_b, names, paths[bkey]))
    threshold = float(meta.get("plantbake:coverageThreshold", 0.5))
    full = bool(sun) and len(sun) == len(sh)
    sun_vis, gain = [], None
    for side, b_chain in enumerate(bounce if full else []):
        key = ("sunvis_front", "sunvis_back")[side]
        if key not in paths:
            break
        chain, meta_v = read_levels(paths[key])
        skip = len(color) - len(chain)
        if skip < 0 or chain[0].shape[:2] != color[skip].shape[:2]:
            raise InputError(f"{key} levels do not match the colour texture's", paths[key])
        sun_vis.append(in_written_order(chain, meta_v, SUN_VISIBILITY_NAMES, paths[key]))
        got = meta_v.get(GAIN_ATTRIBUTE)
        if got is not None:
            got = np.asarray(got, np.float32).reshape(-1)
            if len(got) != SUN_GAIN_BINS or not np.isfinite(got).all() or (got < 0).any():
                raise InputError(f"{GAIN_ATTRIBUTE} holds {len(got)} values, expected "
                                 f"{SUN_GAIN_BINS} finite non-negative ones", paths[key])
            gain = got
    relief = None
    if "relief" in paths:
        chain, meta_r = read_levels(paths["relief"])
        if len(chain) != len(color) or chain[0].shape[:2] != color[0].shape[:2]:
            raise InputError("relief levels do not match the colour texture's", paths["relief"])
        relief = in_written_order(chain, meta_r, RELIEF_NAMES, paths["relief"])
    return Atlas(color=color, sh=sh, coverage_threshold=threshold, color_back=color_back, relief=relief,
                 sun=sun if full else None, bounce=bounce if full else None,
                 sun_visibility=sun_vis if full and len(sun_vis) == len(sh) else None,
                 sun_gain=gain if full and len(sun_vis) == len(sh) else None)
