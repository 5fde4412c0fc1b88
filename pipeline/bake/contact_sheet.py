"""A PNG contact sheet of a baked atlas for people to look at.

One row per mip level (each level scaled to the same thumbnail size, nearest texel, so texels
stay visible), columns:

* ``colour``: the colour composited over a grey checkerboard with its alpha;
* ``alpha``: the (coverage-preserving) alpha, with texels that pass the alpha-test cutoff tinted;
* ``colour back`` when the atlas has one;
* per SH side and band l: band 0 as the RGB of the DC coefficient per colour channel; bands >= 1
  as the (channel-averaged) coefficients m = -1, 0, +1 of the band mapped to RGB around mid-grey
  (0.5 + 0.5 * c / max|c|, normalised per band over level 0).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.model import Atlas, BakedTextures


def _nearest_resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    rows = np.minimum((np.arange(h) + 0.5) * img.shape[0] / h, img.shape[0] - 1).astype(np.int64)
    cols = np.minimum((np.arange(w) + 0.5) * img.shape[1] / w, img.shape[1] - 1).astype(np.int64)
    return img[rows][:, cols]


def _checker(h: int, w: int, cell: int = 8) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    c = (((yy // cell) + (xx // cell)) % 2).astype(np.float32)
    return (0.35 + 0.3 * c)[..., None].repeat(3, -1)


def _sh_band_rgb(sh: np.ndarray, band: int, channels: int, coeffs: int, scale: float) -> np.ndarray:
    """(H, W, 3) visualisation of one SH band of an (H, W, K*C) level."""
    x = sh.reshape(sh.shape[0], sh.shape[1], channels, coeffs)
    if band == 0:
        dc = x[..., 0]
        rgb = dc if channels == 3 else np.repeat(dc, 3, -1)
        return np.clip(rgb / scale, 0.0, 1.0)
    lo = band * band
    sel = x[..., lo:lo + min(3, 2 * band + 1)].mean(2)  # channel-averaged, first 3 m's
    if sel.shape[-1] < 3:
        sel = np.concatenate([sel, np.zeros(sel.shape[:2] + (3 - sel.shape[-1],), sel.dtype)], -1)
    return np.clip(0.5 + 0.5 * sel / scale, 0.0, 1.0)


def contact_sheet_image(atlas: Atlas, channels: int, bands: int, thumb: int = 192,
                        max_levels: int = 8) -> np.ndarray:
    """(H, W, 3) uint8 contact sheet of one atlas (see module docstring)."""
    from PIL import Image, ImageDraw

    aw, ah = atlas.size
    tw = thumb
    th = max(1, int(round(thumb * ah / aw)))
    coeffs = bands * bands
    levels = min(atlas.levels, max_levels)
    titles = ["colour", "alpha"] + (["colour back"] if atlas.color_back is not None else [])
    for s in range(len(atlas.sh)):
        titles += [f"SH {'front' if s == 0 else 'back'} l={b}" for b in range(bands)]
    # Per side and band normalisation from level 0.
    scales = []
    for side in atlas.sh:
        x = side[0].reshape(side[0].shape[0], side[0].shape[1], channels, coeffs)
        sc = []
        for b in range(bands):
            v = x[..., 0] if b == 0 else x[..., b * b:(b + 1) * (b + 1)].mean(2)
            sc.append(max(float(np.abs(v).max()), 1e-8))
        scales.append(sc)
    label_h, gap = 14, 4
    sheet_w = len(titles) * (tw + gap) + gap + 40
    sheet_h = label_h + levels * (th + gap) + gap
    sheet = np.full((sheet_h, sheet_w, 3), 24, np.uint8)
    checker = _checker(th, tw, cell=6)
    for lev in range(levels):
        # Resize first, then composite over a checkerboard of fixed on-sheet size.
        col = _nearest_resize(atlas.color[lev], th, tw)
        a = col[..., 3:4]
        tiles = [col[..., :3] * a + checker * (1 - a)]
        passing = (col[..., 3] >= atlas.coverage_threshold)[..., None]
        tiles.append(np.where(passing, np.concatenate([a * 0.6, a, a * 0.6], -1), np.repeat(a, 3, -1)))
        if atlas.color_back is not None:
            cb = _nearest_resize(atlas.color_back[lev], th, tw)
            tiles.append(cb[..., :3] * cb[..., 3:4] + checker * (1 - cb[..., 3:4]))
        for s, side in enumerate(atlas.sh):
            for b in range(bands):
                tiles.append(_sh_band_rgb(_nearest_resize(side[lev], th, tw), b, channels, coeffs, scales[s][b]))
        y = label_h + gap + lev * (th + gap)
        for j, t in enumerate(tiles):
            x = 40 + gap + j * (tw + gap)
            sheet[y:y + th, x:x + tw] = np.round(np.clip(t, 0, 1) * 255).astype(np.uint8)
    img = Image.fromarray(sheet)
    draw = ImageDraw.Draw(img)
    for j, t in enumerate(titles):
        draw.text((40 + gap + j * (tw + gap), 1), t, fill=(230, 230, 230))
    for lev in range(levels):
        h, w = atlas.color[lev].shape[:2]
        draw.text((2, label_h + gap + lev * (th + gap) + th // 2 - 6), f"L{lev}\n{w}", fill=(230, 230, 230))
    return np.asarray(img)


def write_contact_sheet(baked: BakedTextures, path: str | Path, thumb: int = 192,
                        max_levels: int = 8) -> list[Path]:
    """Write one contact sheet PNG per atlas: ``path`` for atlas 0, ``<stem>_<i><suffix>`` for the
    others. Returns the written paths."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for i, atlas in enumerate(baked.atlases):
        p = path if i == 0 else path.with_name(f"{path.stem}_{i}{path.suffix or '.png'}")
        img = contact_sheet_image(atlas, baked.channels, baked.bands, thumb, max_levels)
        Image.fromarray(img).save(p)
        out.append(p)
    return out
