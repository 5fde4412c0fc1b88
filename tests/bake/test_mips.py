"""Mip building blocks: coverage-weighted downsample, push-pull, coverage-preserving alpha."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.bake.mips import (
    alpha_test_coverage,
    area_preserving_alpha,
    box_sum,
    build_mip_chain,
    coverage_fraction_levels,
    coverage_preserving_scale,
    downsample,
    push_pull,
)


def test_downsample_weights_by_coverage():
    cov = np.array([[1.0, 0.0], [0.5, 0.0]], np.float32)
    val = np.array([[[2.0], [100.0]], [[4.0], [-50.0]]], np.float32)  # uncovered values ignored
    c, (v,) = downsample(cov, [val])
    assert c.shape == (1, 1) and c[0, 0] == pytest.approx(0.375)
    assert v[0, 0, 0] == pytest.approx((2 * 1 + 4 * 0.5) / 1.5)


def test_downsample_odd_sizes_and_box_sum():
    a = np.ones((5, 3, 2), np.float32)
    s = box_sum(a)
    assert s.shape == (3, 2, 2)
    assert s[..., 0].tolist() == [[4, 2], [4, 2], [2, 1]]
    c, (v,) = downsample(np.ones((5, 3), np.float32), [a])
    assert c.shape == (3, 2) and np.all(v == 1)


def test_push_pull_keeps_known_and_fills_all():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(37, 53, 5)).astype(np.float32)
    known = rng.random((37, 53)) < 0.05
    f = push_pull(v, known)
    assert np.isfinite(f).all()
    assert np.array_equal(f[known], v[known])
    # Convex combinations of the known values only.
    assert f.min() >= v[known].min() - 1e-5 and f.max() <= v[known].max() + 1e-5


def test_push_pull_constant_and_single_texel():
    v = np.zeros((16, 16, 3), np.float32)
    known = np.zeros((16, 16), bool)
    known[3, 12] = True
    v[3, 12] = (1.0, -2.0, 0.5)
    f = push_pull(v, known)
    assert np.allclose(f, v[3, 12])  # one known texel fills everything with its value


def test_push_pull_all_empty_level_uses_fallback():
    v = np.full((8, 4, 2), np.nan, np.float32)  # undefined data under empty texels
    f = push_pull(v, np.zeros((8, 4), bool), fallback=np.array([0.25, -1.0]))
    assert np.isfinite(f).all() and np.allclose(f[..., 0], 0.25) and np.allclose(f[..., 1], -1.0)
    assert np.all(push_pull(v, np.zeros((8, 4), bool)) == 0)


def test_push_pull_one_texel_level():
    v = np.array([[[3.0, 4.0]]], np.float32)
    assert np.array_equal(push_pull(v, np.ones((1, 1), bool)), v)
    assert np.array_equal(push_pull(v, np.zeros((1, 1), bool), np.array([1.0, 2.0])), [[[1.0, 2.0]]])
    # Lines of width 1 (atlas tail levels).
    line = np.arange(7, dtype=np.float32).reshape(1, 7, 1)
    known = np.zeros((1, 7), bool)
    known[0, [1, 5]] = True
    f = push_pull(line, known)
    assert f[0, 1, 0] == 1 and f[0, 5, 0] == 5 and 1 <= f[0, 3, 0] <= 5


def test_push_pull_ignores_undefined_values_under_empty_texels():
    v = np.full((6, 6, 1), np.nan, np.float32)
    known = np.zeros((6, 6), bool)
    known[2:4, 2:4] = True
    v[known] = 1.0
    assert np.allclose(push_pull(v, known), 1.0)


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), p=st.floats(0.0, 1.0), seed=st.integers(0, 10**6))
def test_push_pull_property(h, w, p, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(h, w, 2)).astype(np.float32)
    known = rng.random((h, w)) < p
    f = push_pull(v, known, fallback=np.array([7.0, 7.0]))
    assert f.shape == v.shape and np.isfinite(f).all()
    assert np.array_equal(f[known], v[known])
    if known.any():
        assert f.min() >= v[known].min() - 1e-4 and f.max() <= v[known].max() + 1e-4
    else:
        assert np.all(f == 7.0)


def test_coverage_preserving_scale_is_exact():
    rng = np.random.default_rng(1)
    a = rng.random((64, 64)).astype(np.float32) ** 3
    for target in (0.0, 0.01, 0.2, 0.5, 0.97):
        s = coverage_preserving_scale(a, target, 0.5)
        got = alpha_test_coverage(np.clip(a * s, 0, 1), 0.5)
        assert abs(got - target) <= 1.5 / a.size
    # Nothing positive: never scaled, coverage stays 0.
    assert coverage_preserving_scale(np.zeros((4, 4)), 0.3, 0.5) == 1.0


def thin_leaves(n=256, seed=0):
    """Anti-aliased coverage of thin strokes (needles): plain averaging thins them out."""
    rng = np.random.default_rng(seed)
    cov = np.zeros((n, n), np.float32)
    yy, xx = np.mgrid[0:n, 0:n]
    for _ in range(40):
        x0, y0 = rng.uniform(0, n, 2)
        ang = rng.uniform(0, np.pi)
        d = np.abs((xx - x0) * np.sin(ang) - (yy - y0) * np.cos(ang))
        along = (xx - x0) * np.cos(ang) + (yy - y0) * np.sin(ang)
        cov = np.maximum(cov, (np.clip(1.2 - d, 0, 1) * (np.abs(along) < 40)).astype(np.float32))
    return cov


def test_mip_chain_keeps_alpha_test_coverage_where_plain_averaging_loses_it():
    cov = thin_leaves()
    # Constant under the leaves, garbage (never to be used) elsewhere.
    layer = np.stack([np.where(cov > 0, 2.0, 1e6), np.where(cov > 0, 0.0, -1e6)], -1).astype(np.float32)
    alphas, covs, (chain,) = build_mip_chain(cov, [layer], None, 0.5, [np.zeros(2)])
    assert len(alphas) == 9 and alphas[-1].shape == (1, 1)
    c0 = alpha_test_coverage(alphas[0], 0.5)
    plain_lost = False
    for lev in range(1, 6):
        got = alpha_test_coverage(alphas[lev], 0.5)
        expected = c0 * alphas[lev].size  # texels that should pass at this level
        # 5 %, or half a texel where a level is too small to resolve 5 % (level 5: 8x8).
        assert abs(got / c0 - 1) <= max(0.05, 0.5 / expected + 1e-9), (lev, got, c0)
        plain = alpha_test_coverage(covs[lev], 0.5)
        plain_lost |= plain < 0.8 * c0
        # SH-like layers: coverage-weighted means of covered texels only, dilated elsewhere.
        assert np.isfinite(chain[lev]).all()
        assert np.allclose(chain[lev][..., 0], 2.0, atol=1e-5)
        assert np.allclose(chain[lev][..., 1], 0.0, atol=1e-5)
    assert plain_lost, "test data should show the problem the rescale fixes"


def test_mip_chain_all_empty_and_tiny():
    alphas, covs, (chain,) = build_mip_chain(np.zeros((8, 8), np.float32), [np.zeros((8, 8, 3), np.float32)],
                                             None, 0.5, [np.array([1.0, 2.0, 3.0])])
    assert len(alphas) == 4
    for a, c in zip(alphas, chain):
        assert np.all(a == 0) and np.allclose(c, [1, 2, 3])
    alphas, _, (chain,) = build_mip_chain(np.ones((1, 1), np.float32), [np.ones((1, 1, 1), np.float32)])
    assert len(alphas) == 1 and alphas[0][0, 0] == 1


def test_area_preserving_alpha_passes_what_a_strand_covers():
    # a field of strands 0.3 texel wide: a fixed cut passes nothing, the level-0 alpha as much as covered
    cov = np.zeros((64, 64), np.float32)
    cov[:, ::4] = 0.3
    a = area_preserving_alpha(cov, 0.5)
    assert (cov >= 0.5).mean() == 0.0
    assert abs((a >= 0.5).mean() - cov.mean()) < 1.0 / 64
    # a resolved leaf: interior and outside untouched, the pass count its area to a texel or two
    y, x = np.mgrid[0:64, 0:64] + 0.5
    disc = np.clip(20.5 - np.hypot(x - 32, y - 32), 0, 1).astype(np.float32)
    d = area_preserving_alpha(disc, 0.5)
    assert np.array_equal(d[(disc == 0) | (disc == 1)], disc[(disc == 0) | (disc == 1)])
    assert abs(int((d >= 0.5).sum()) - float(disc.sum())) <= 2
    fr = coverage_fraction_levels(a, 0.5, 4)
    assert [f.shape for f in fr] == [(64, 64), (32, 32), (16, 16), (8, 8)]
    assert abs(fr[3].mean() - (a >= 0.5).mean()) < 1e-6


def test_area_preserving_alpha_keeps_a_lone_strand():
    """One strand per row (a small card of hanging strands): the row's own error diffusion ends
    with the strand's 0.3 texel unspent (0.15 + 0.15 when it straddles two columns: nothing
    passed at all before the count was settled over the image); now the image passes
    round(sum of coverage) texels, on the strand, and a full image's edges stay put."""
    for cols, c in (((20,), 0.3), ((20, 21), 0.15), ((5, 40), 0.2)):
        cov = np.zeros((64, 48), np.float32)
        cov[:, list(cols)] = c
        a = area_preserving_alpha(cov, 0.5)
        passed = a >= 0.5
        assert int(passed.sum()) == round(float(cov.sum())), (cols, c)
        assert not passed[cov == 0].any()
        # spread along the strand: every 8-row block passes its share to within two texels
        blocks = passed.reshape(8, 8, 48).sum((1, 2))
        assert blocks.max() - blocks.min() <= 2, blocks
    # surplus settled too: rows of texels at 0.6 each pass one texel more than they cover
    cov = np.zeros((32, 32), np.float32)
    cov[:, 3] = 0.6
    a = area_preserving_alpha(cov, 0.5)
    assert int((a >= 0.5).sum()) == round(float(cov.sum()))


def test_coverage_fractions_counted_inside_the_islands():
    # a strip (columns 8..15 of 32) half covered, full rows of cut texels outside it: counted over
    # the strip only, every level (down to 1x1) holds the strip's 0.5, not the 0.66 of the image
    a = np.zeros((32, 32), np.float32)
    a[::2, 8:16] = 1.0
    a[:, :8] = a[:, 16:] = np.where(np.arange(32)[:, None] % 3 == 0, 1.0, 0.0)
    inside = np.zeros((32, 32), bool)
    inside[:, 8:16] = True
    fr = coverage_fraction_levels(a, 0.5, 6, inside)
    assert np.array_equal(fr[0], a)
    for lv in fr[1:]:
        assert np.all(np.isfinite(lv)) and lv.min() >= 0 and lv.max() <= 1
    assert fr[5].shape == (1, 1) and abs(float(fr[5][0, 0]) - 0.5) < 1e-6
    assert abs(float(fr[3][:, 1].mean()) - 0.5) < 1e-6  # the 4x4-texel blocks of the strip
    plain = coverage_fraction_levels(a, 0.5, 6)
    assert abs(float(plain[5][0, 0]) - float((a >= 0.5).mean())) < 1e-6
