"""Atlas packing of billboard cells with rectpack (MaxRects, best short side fit, no rotation).

A *cell* is a billboard's texel rectangle plus its gutter margin on each side (see
pipeline/raster.py), so packed cells never overlap and two billboards' rectangles are always at
least ``2 * margin`` texels apart. Cell sizes are multiples of ``align`` (= 2**(mip_levels-1)),
packed in units of ``align``, so every cell starts on an ``align`` boundary and each texel of
mip level l < mip_levels belongs to exactly one cell: per-cell mip chains drop into the atlas
levels exactly.

Atlas sizes are powers of two (each side <= ``max_size``): the smallest power-of-two rectangle
(by area, then squareness) that holds all cells; when even ``max_size x max_size`` does not, the
cells go into several atlases, each shrunk to the smallest power-of-two size that holds its cells.
"""
from __future__ import annotations

import math

import numpy as np
import rectpack

from pipeline.errors import SettingsError


def _pow2_ceil(n: int) -> int:
    return 1 << max(0, int(math.ceil(math.log2(max(n, 1)))))


def _candidates(min_w: int, min_h: int, area: int, max_size: int) -> list[tuple[int, int]]:
    """Power-of-two (W, H) at least (min_w, min_h) and of area >= area, smallest first."""
    out = []
    w = _pow2_ceil(min_w)
    while w <= max_size:
        h = _pow2_ceil(min_h)
        while h <= max_size:
            if w * h >= area:
                out.append((w, h))
            h *= 2
        w *= 2
    # Smallest area first; among equals the squarer (then the wider) one.
    out.sort(key=lambda s: (s[0] * s[1], abs(math.log2(s[0] / s[1])), -s[0]))
    return out


def _pack_one_bin(sizes: np.ndarray, ids: list[int], bw: int, bh: int):
    """Try to pack cells ``ids`` into one (bw, bh) bin; returns {id: (x, y)} or None."""
    p = rectpack.newPacker(rotation=False)
    for i in ids:
        p.add_rect(int(sizes[i, 0]), int(sizes[i, 1]), rid=int(i))
    p.add_bin(bw, bh, count=1)
    p.pack()
    rects = p.rect_list()
    if len(rects) != len(ids):
        return None
    return {rid: (x, y) for (_, x, y, _, _, rid) in rects}


def _smallest_fit(sizes: np.ndarray, ids: list[int], max_size: int):
    sub = sizes[ids]
    for bw, bh in _candidates(int(sub[:, 0].max()), int(sub[:, 1].max()), int((sub[:, 0] * sub[:, 1]).sum()), max_size):
        pos = _pack_one_bin(sizes, ids, bw, bh)
        if pos is not None:
            return (bw, bh), pos
    return None


def pack_cells(cell_sizes: np.ndarray, max_size: int, align: int = 1):
    """Pack (N, 2) integer cell sizes (w, h), each a multiple of ``align``.

    Returns (positions (N, 3) int64 rows (atlas, x, y) of each cell's top-left texel, with y down,
    atlas_sizes list of (W, H)). Deterministic for the same input.
    """
    sizes = np.asarray(cell_sizes, np.int64).reshape(-1, 2)
    if max_size < 1 or (max_size & (max_size - 1)):
        raise SettingsError(f"max atlas size must be a power of two, got {max_size}")
    if len(sizes) == 0:
        return np.zeros((0, 3), np.int64), []
    if np.any(sizes % align):
        raise ValueError("cell sizes must be multiples of align")
    if np.any(sizes > max_size):
        raise SettingsError(
            f"a billboard cell of {int(sizes.max())} texels exceeds the maximum atlas size {max_size}; "
            "lower the texel density or max texels per billboard"
        )
    units = sizes // align
    max_units = max_size // align
    ids = list(range(len(sizes)))
    positions = np.zeros((len(sizes), 3), np.int64)
    one = _smallest_fit(units, ids, max_units)
    if one is not None:
        groups = [one]
    else:
        p = rectpack.newPacker(rotation=False)
        for i in ids:
            p.add_rect(int(units[i, 0]), int(units[i, 1]), rid=i)
        p.add_bin(max_units, max_units, count=float("inf"))
        p.pack()
        by_bin: dict[int, dict[int, tuple[int, int]]] = {}
        for b, x, y, _, _, rid in p.rect_list():
            by_bin.setdefault(b, {})[rid] = (x, y)
        if sum(len(v) for v in by_bin.values()) != len(ids):
            raise SettingsError("atlas packing failed: a cell does not fit the maximum atlas size")
        groups = []
        for b in sorted(by_bin):
            members = sorted(by_bin[b])
            fit = _smallest_fit(units, members, max_units)
            groups.append(fit if fit is not None else ((max_units, max_units), by_bin[b]))
    atlas_sizes = []
    for a, ((bw, bh), pos) in enumerate(groups):
        atlas_sizes.append((bw * align, bh * align))
        for rid, (x, y) in pos.items():
            positions[rid] = (a, x * align, y * align)
    return positions, atlas_sizes


def rects_overlap_or_touch(rects: np.ndarray, gap: int) -> list[tuple[int, int]]:
    """Pairs (i, j) of (N, 5) rects (atlas, x, y, w, h) in the same atlas closer than ``gap`` texels
    (separation measured along the axis where they are apart). Used by tests and sanity checks."""
    bad = []
    r = np.asarray(rects, np.int64)
    for i in range(len(r)):
        same = np.nonzero((r[:, 0] == r[i, 0]) & (np.arange(len(r)) > i))[0]
        if not len(same):
            continue
        o = r[same]
        sep_x = np.maximum(o[:, 1] - (r[i, 1] + r[i, 3]), r[i, 1] - (o[:, 1] + o[:, 3]))
        sep_y = np.maximum(o[:, 2] - (r[i, 2] + r[i, 4]), r[i, 2] - (o[:, 2] + o[:, 4]))
        close = np.maximum(sep_x, sep_y) < gap
        bad.extend((i, int(j)) for j in same[close])
    return bad
