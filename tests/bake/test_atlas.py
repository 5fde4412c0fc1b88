"""Atlas packing: no overlaps, gutters kept, power-of-two sizes, several atlases."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.bake.atlas import pack_cells, rects_overlap_or_touch
from pipeline.errors import SettingsError


def cells(n, seed=0, align=16, lo=1, hi=12):
    rng = np.random.default_rng(seed)
    return rng.integers(lo, hi, (n, 2)) * align


def check_packing(sizes, positions, atlas_sizes, max_size, align):
    assert len(positions) == len(sizes)
    for (w, h) in atlas_sizes:
        assert w & (w - 1) == 0 and h & (h - 1) == 0 and w <= max_size and h <= max_size
    rects = np.c_[positions, sizes]
    for (a, x, y, w, h) in rects:
        aw, ah = atlas_sizes[a]
        assert 0 <= x and x + w <= aw and 0 <= y and y + h <= ah
        assert x % align == 0 and y % align == 0
    # Cells may touch but never overlap.
    assert rects_overlap_or_touch(rects, 0) == []
    return rects


def test_pack_one_atlas_and_gutter_between_contents():
    align, pad = 16, 16
    content = cells(60, align=1, lo=5, hi=150)
    sizes = (content + 2 * pad + align - 1) // align * align
    pos, atl = pack_cells(sizes, 4096, align)
    assert len(atl) == 1
    check_packing(sizes, pos, atl, 4096, align)
    rects = np.c_[pos[:, :1], pos[:, 1:] + pad, content]
    assert rects_overlap_or_touch(rects, 2 * pad) == []
    # Reasonably tight: the atlas is at most 4x the cells' area (power-of-two rounding included).
    w, h = atl[0]
    assert w * h <= 4 * (sizes[:, 0] * sizes[:, 1]).sum()


def test_pack_several_atlases_when_one_is_too_small():
    sizes = cells(80, seed=1, align=16, lo=4, hi=16)
    pos, atl = pack_cells(sizes, 512, 16)
    assert len(atl) > 1
    check_packing(sizes, pos, atl, 512, 16)
    assert set(pos[:, 0]) == set(range(len(atl)))


def test_pack_is_deterministic_and_handles_empty():
    sizes = cells(30, seed=2)
    a = pack_cells(sizes, 2048, 16)
    b = pack_cells(sizes, 2048, 16)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    pos, atl = pack_cells(np.zeros((0, 2), np.int64), 1024, 16)
    assert len(pos) == 0 and atl == []


def test_pack_rejects_bad_sizes():
    with pytest.raises(SettingsError):
        pack_cells(np.array([[4096, 16]]), 2048, 16)
    with pytest.raises(SettingsError):
        pack_cells(np.array([[16, 16]]), 1000, 16)


def test_overlap_detector_finds_close_rects():
    rects = np.array([(0, 0, 0, 10, 10), (0, 12, 0, 10, 10), (1, 0, 0, 10, 10)])
    assert rects_overlap_or_touch(rects, 2) == []
    assert rects_overlap_or_touch(rects, 3) == [(0, 1)]
    assert rects_overlap_or_touch(np.array([(0, 0, 0, 10, 10), (0, 5, 5, 10, 10)]), 0) == [(0, 1)]
