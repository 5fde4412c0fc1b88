"""Mip chains for alpha-tested billboard textures (all plain vectorised numpy).

Three fixes for the three failure modes of filtering cut-out textures (colour bleeding from
empty texels, bleeding between atlas cells, alpha-test coverage loss at distance):

* ``downsample``: coverage-weighted 2x2 averaging. Colour (linear) and SH transfer are averaged
  with the texel coverage as weight -- SH is linear, so this is the exact downsample of the
  covered surface; empty texels never leak into the average.
* ``push_pull``: every empty texel of every level gets a value pulled from the nearest covered
  texels (pull: weighted pyramid down to 1x1; push: bilinear upsampling back, blended in where the
  finer level has no data), so bilinear filtering and mips never fetch undefined or zero values
  next to leaves. Known texels keep their values exactly.
* ``coverage_preserving_scale``: Castano 2010. Averaged alpha loses alpha-test coverage (thin
  leaves vanish at distance); per level we find the alpha scale that keeps the fraction of texels
  passing the cutoff equal to level 0's, solved exactly from the sorted alphas. With
  ``preserve_area`` level 0 is fixed too (``area_preserving_alpha``): a strand thinner than a texel
  (coverage 0.3 along a row of texels) fails a fixed cutoff before any mip is made.
* ``near_mask``: the texels within a Chebyshev radius of covered ones (the bake keeps transfer
  values there only: farther texels are never sampled and hold one constant, which compresses).
* ``coverage_fraction_levels``: the alpha the renderer samples itself (renderer/render.py): level 0
  as is, every coarser level the box mean of level 0's alpha-test mask, i.e. the fraction of the
  texel's footprint that a hard cut of level 0 covers. A stochastic per-sample test on that
  fraction keeps coverage at any distance, even where a whole leaf falls inside one texel (a
  fixed cutoff on a 1x1 level keeps all or nothing).

Images are (H, W, C) float32, coverage/alpha (H, W) float32 in [0, 1]. Odd sizes round up (the
last row/column is averaged with an empty partner); power-of-two sizes halve exactly.
"""
from __future__ import annotations

import numpy as np


def level_shape(h: int, w: int) -> tuple[int, int]:
    """Shape of the next level (ceil halving, at least 1)."""
    return max(1, (h + 1) // 2), max(1, (w + 1) // 2)


def _sl(axis: int, ndim: int, sl: slice) -> tuple:
    idx = [slice(None)] * ndim
    idx[axis] = sl
    return tuple(idx)


def _pair_sum(a: np.ndarray, axis: int) -> np.ndarray:
    """Sum neighbouring pairs along ``axis`` (an odd last element stays alone); length 1 stays."""
    n = a.shape[axis]
    if n == 1:
        return a
    even = a[_sl(axis, a.ndim, slice(0, n - n % 2, 2))]
    odd = a[_sl(axis, a.ndim, slice(1, n, 2))]
    s = even + odd
    if n % 2:
        s = np.concatenate([s, a[_sl(axis, a.ndim, slice(n - 1, n))]], axis)
    return s


def box_sum(a: np.ndarray) -> np.ndarray:
    """2x2 sums of an (H, W, ...) array -> level_shape(H, W) + trailing."""
    return _pair_sum(_pair_sum(a, 0), 1)


def _child_count(h: int, w: int) -> float:
    return float((2 if h > 1 else 1) * (2 if w > 1 else 1))


def downsample(coverage: np.ndarray, layers: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """One mip step.

    coverage: (H, W) fraction of each texel covered by opaque surface (the *unscaled* alpha).
    layers: (H, W, C) values, meaningful where coverage > 0.
    Returns the next level's coverage (box mean) and the coverage-weighted mean of each layer
    (0 where the 2x2 block has no coverage; fill those with ``push_pull``).
    """
    h, w = coverage.shape
    cov = np.asarray(coverage, np.float32)
    wsum = box_sum(cov)
    cov_next = wsum * np.float32(1.0 / _child_count(h, w))
    inv = (np.float32(1.0) / np.maximum(wsum, np.float32(1e-30)))[..., None]
    out = []
    for layer in layers:
        s = box_sum(np.asarray(layer, np.float32) * cov[..., None])  # 0 where the block is empty
        s *= inv
        out.append(s)
    return cov_next, out


def _upsample_axis(a: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Bilinear 2x upsampling of ``axis`` (edge-clamped, centre-aligned), cropped to length n.
    Returns a new C-contiguous float32 array (or ``a`` itself when the length is unchanged)."""
    m = a.shape[axis]
    if m == n:
        return a
    nd = a.ndim
    shape = list(a.shape)
    shape[axis] = 2 * m
    out = np.empty(shape, np.float32)
    even = out[_sl(axis, nd, slice(0, None, 2))]
    odd = out[_sl(axis, nd, slice(1, None, 2))]
    np.multiply(a, np.float32(0.75), out=even)
    np.multiply(a, np.float32(0.75), out=odd)
    q = np.float32(0.25)
    even[_sl(axis, nd, slice(1, None))] += q * a[_sl(axis, nd, slice(0, m - 1))]
    even[_sl(axis, nd, slice(0, 1))] += q * a[_sl(axis, nd, slice(0, 1))]
    odd[_sl(axis, nd, slice(0, m - 1))] += q * a[_sl(axis, nd, slice(1, None))]
    odd[_sl(axis, nd, slice(m - 1, m))] += q * a[_sl(axis, nd, slice(m - 1, m))]
    if n != 2 * m:
        out = np.ascontiguousarray(out[_sl(axis, nd, slice(0, n))])
    return out


def push_pull_levels(values: np.ndarray, known: np.ndarray, fallback: np.ndarray | None = None,
                     levels: int = 1) -> list[np.ndarray]:
    """Push-pull fill of ``values`` (H, W, C) where ``known`` (H, W) is False, returned for the
    first ``levels`` levels of its pyramid (level 0 = the input's size, then ceil halving).

    Pull: each coarser level is the mean of the known texels below it (known if any is). Push:
    from the coarsest level up, a texel not known at its level takes the bilinear upsampling of
    the filled coarser level. (Gortler et al. 1996 with binary weights.) Known level-0 texels keep
    their values exactly; at coarser levels known texels hold the pull means. When nothing is known
    (an all-empty image) every texel gets ``fallback`` (C,) (zeros if None). Always finite.
    """
    values = np.asarray(values, np.float32)
    known = np.asarray(known, bool)
    h, w, c = values.shape
    shapes = [(h, w)]
    while shapes[-1] != (1, 1):
        shapes.append(level_shape(*shapes[-1]))
    if not known.any():
        fb = np.zeros(c, np.float32) if fallback is None else np.asarray(fallback, np.float32).reshape(c)
        return [np.broadcast_to(fb, sh + (c,)).copy() for sh in shapes[:levels]]
    val = np.where(known[..., None], values, np.float32(0.0))
    pyramid = [(val, known)]
    wsum = known.astype(np.float32)
    while val.shape[0] > 1 or val.shape[1] > 1:
        s = box_sum(val)  # val is 0 where unknown, so this sums the known texels
        ws = box_sum(wsum)
        val = s * (np.float32(1.0) / np.maximum(ws, np.float32(1.0)))[..., None]
        # Binary weights: a coarse texel is known when any texel below it is.
        wsum = (ws > 0).astype(np.float32)
        pyramid.append((val, ws > 0))
    filled = pyramid[-1][0]
    out = [filled]
    # _upsample_axis returns a fresh buffer whenever a side changes (always the case between two
    # pyramid levels), so filling ``up`` in place never touches a coarser level kept in ``out``.
    for val, kn in reversed(pyramid[:-1]):
        up = _upsample_axis(_upsample_axis(filled, val.shape[0], 0), val.shape[1], 1)
        np.copyto(up, val, where=kn[..., None])
        filled = up
        out.append(filled)
    out.reverse()
    np.copyto(out[0], values, where=known[..., None])
    return out[:levels]


def push_pull(values: np.ndarray, known: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Fill the texels where ``known`` is False from their surroundings (see push_pull_levels).

    values: (H, W, C); known: (H, W) bool. Known texels are returned unchanged; an all-empty
    image gets ``fallback`` (zeros if None). Returns a new (H, W, C) float32 array.
    """
    if np.all(known):
        return np.array(values, np.float32, copy=True)
    return push_pull_levels(values, known, fallback, 1)[0]


def near_mask(known: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool: texels within Chebyshev distance ``radius`` (texels, >= 0) of a True texel of
    ``known`` (H, W) -- a square dilation, separable, by running sums (cost independent of radius)."""
    k = np.asarray(known, bool)
    if radius < 0:
        raise ValueError(f"radius {radius} < 0")
    for axis in (0, 1):
        n = k.shape[axis]
        c = np.cumsum(k, axis=axis, dtype=np.int32)
        c = np.concatenate([np.zeros_like(np.take(c, [0], axis)), c], axis)  # c[i] = k[:i].sum()
        i = np.arange(n)
        hi, lo = np.minimum(i + radius + 1, n), np.maximum(i - radius, 0)
        k = (np.take(c, hi, axis) - np.take(c, lo, axis)) > 0
    return k


def alpha_test_coverage(alpha: np.ndarray, cutoff: float) -> float:
    """Fraction of texels whose alpha passes the cutoff (alpha >= cutoff)."""
    a = np.asarray(alpha)
    return float(np.count_nonzero(a >= cutoff)) / max(a.size, 1)


def coverage_preserving_scale(alpha: np.ndarray, target: float, cutoff: float) -> float:
    """Scale s so that ``clip(alpha * s, 0, 1)`` passes ``cutoff`` on a fraction ``target`` of texels.

    Exact from the order statistics: with k = round(target * N), the k-th largest alpha is put just
    above the cutoff. Ties may let a few more texels pass. Texels with alpha 0 never pass.
    """
    a = np.asarray(alpha, np.float64).ravel()
    n = a.size
    if n == 0:
        return 1.0
    k = int(round(float(target) * n))
    amax = float(a.max())
    if k <= 0:
        # Nothing may pass: scale the largest alpha just below the cutoff (never scale up).
        return 1.0 if amax < cutoff else cutoff / amax * (1.0 - 1e-6)
    k = min(k, n)
    desc = -np.sort(-a)
    ak = float(desc[k - 1])  # k-th largest
    if ak <= 0.0:
        positive = a[a > 0]
        return 1.0 if not len(positive) else cutoff / float(positive.min()) * (1.0 + 1e-6)
    # A uniform scale cannot split texels of equal alpha: either all texels equal to the k-th
    # largest pass (>= k texels) or none does (< k). Take whichever count is nearer k.
    n_ge = int(np.searchsorted(-desc, -ak, side="right"))  # texels >= ak
    above = desc[:k][desc[:k] > ak]
    n_gt = len(above)
    if n_ge - k > k - n_gt and n_gt > 0:
        # Put the smallest alpha above ak just over the cutoff: ak stays below.
        a_next = float(above.min())
        mid = 0.5 * (a_next + ak)
        return cutoff / mid
    return cutoff / ak * (1.0 + 1e-6)


def scale_alpha(alpha: np.ndarray, scale: float) -> np.ndarray:
    return np.clip(np.asarray(alpha, np.float32) * np.float32(scale), 0.0, 1.0).astype(np.float32)


def build_mip_chain(
    coverage0: np.ndarray,
    layers0: list[np.ndarray],
    levels: int | None = None,
    cutoff: float = 0.5,
    fallbacks: list[np.ndarray | None] | None = None,
    target_coverage: float | None = None,
    preserve_area: bool = False,
    first: list[int] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], list[list[np.ndarray | None]]]:
    """Full treatment of one image: levels 0..levels-1 (None: down to 1x1).

    coverage0: (H, W) level-0 coverage (also level 0's alpha). layers0: (H, W, C_i) images.
    Every level's layers are push-pull filled under zero coverage; every level's alpha is the
    box-filtered coverage rescaled to keep ``target_coverage`` (default: level 0's alpha-test
    coverage; with ``preserve_area`` level 0's alpha is ``area_preserving_alpha`` and the target
    what it passes) passing ``cutoff``.
    first: per layer the first level wanted (default 0): the levels before it are None, and the
    layer's push-pull pyramid starts at that level (its covered texels are the same
    coverage-weighted means; its empty ones are filled from that level's, not level 0's, known
    texels: the atlas's lighting chains start coarser than the colour's, and filling the levels
    they drop was most of the sun table's mip cost).
    Returns (alpha per level, unscaled coverage per level, per layer a list of levels).
    """
    fallbacks = fallbacks or [None] * len(layers0)
    first = list(first) if first is not None else [0] * len(layers0)
    cov = np.asarray(coverage0, np.float32)
    if target_coverage is None:
        target_coverage = alpha_test_coverage(cov, cutoff)
    if levels is None:
        levels = int(np.ceil(np.log2(max(cov.shape)))) + 1 if max(cov.shape) > 1 else 1
    covs, alphas = [], []
    chains: list[list[np.ndarray]] = [[] for _ in layers0]
    known0 = cov > 0
    # Values under empty texels are never used (and may be undefined): zero them once so the
    # coverage-weighted sums below stay finite.
    # (a contiguous copy, then the empty texels zeroed: 1.4x faster than np.where on the stack's
    # channel slices, which are strided views)
    empty0 = ~known0
    layers = [np.array(x, np.float32, order="C") for x in layers0]
    for x in layers:
        x[empty0] = 0.0
    # One push-pull pyramid of level 0 fills the empty texels of every level.
    available, shape = 1, cov.shape
    while shape != (1, 1):
        shape, available = level_shape(*shape), available + 1
    if levels > available:
        raise ValueError(f"{levels} levels requested but a {cov.shape} image has {available}")
    if any(not 0 <= f < levels for f in first):
        raise ValueError(f"first levels {first} outside 0..{levels - 1}")
    fills: list[list[np.ndarray] | None] = [push_pull_levels(x, known0, fb, levels) if f == 0 else None
                                            for x, fb, f in zip(layers, fallbacks, first)]
    for lev in range(levels):
        if lev > 0:
            cov, layers = downsample(cov, layers)
        known = cov > 0
        covs.append(cov)
        if lev == 0:
            alphas.append(area_preserving_alpha(cov, cutoff) if preserve_area else cov)
            if preserve_area:  # the coarser levels keep what level 0 passes
                target_coverage = alpha_test_coverage(alphas[0], cutoff)
        else:
            alphas.append(scale_alpha(cov, coverage_preserving_scale(cov, target_coverage, cutoff)))
        for k, (ch, x, f) in enumerate(zip(chains, layers, first)):
            if lev < f:
                ch.append(None)
                continue
            if fills[k] is None:  # the layer's own pyramid, from its first level
                fills[k] = [None] * f + push_pull_levels(x, known, fallbacks[k], levels - f)
            np.copyto(fills[k][lev], x, where=known[..., None])
            ch.append(fills[k][lev])
    return alphas, covs, chains


# 8x8 Bayer matrix: ordered-dither thresholds (i + 0.5) / 64 in (0, 1), every 8x8 tile uniform.
_B2 = np.array([[0, 2], [3, 1]])
_B4 = np.block([[4 * _B2, 4 * _B2 + 2], [4 * _B2 + 3, 4 * _B2 + 1]])
BAYER8 = ((np.block([[4 * _B4, 4 * _B4 + 2], [4 * _B4 + 3, 4 * _B4 + 1]]) + 0.5) / 64.0).astype(np.float32)


def area_preserving_alpha(coverage: np.ndarray, cutoff: float) -> np.ndarray:
    """Level-0 alpha (H, W) whose alpha test covers what ``coverage`` (H, W) covers in area.

    A fixed cut keeps a texel when its coverage reaches the cutoff: right on the straight edge of a
    resolved leaf (an edge texel below the cutoff is balanced by one above), wrong for anything
    thinner than a texel (a strand of coverage 0.3 vanishes). Here the pass/fail decision is made
    by error diffusion along each row (the error carried to the next texel, rows side by side in
    one vector), with the threshold jittered by an 8x8 ordered-dither matrix so that neighbouring
    rows do not lock into the same pattern: every row passes as many texels as it covers in area
    (to within one texel), a leaf's clean edge stays where the cut puts it. What each row's end
    leaves over is then settled over the whole image (``_settle_count``): a row crossed by a
    single strand 0.3 texel wide covers 0.3 texel and passes none, and a small card of hanging
    strands is made of such rows (the shared willow at error bound 0.01 lost 4 % of its cut area,
    3-5 % of its coverage against the path tracer), so the rows left short pass one texel more
    each, those short the most first, until the image passes round(sum of coverage) texels.
    Empty texels never pass, fully covered ones always do. Alpha: the coverage where the
    decision agrees with the fixed cut; 1 for a texel below the cutoff that passes (magnified,
    the bilinear cut around a lone texel then covers about one texel); cutoff - 2/255 for one
    above it that fails. float32.
    """
    cov = np.asarray(coverage, np.float32)
    h, w = cov.shape
    jitter = (np.tile(BAYER8, (h // 8 + 1, w // 8 + 1))[:h, :w] - np.float32(0.5)) * np.float32(0.5)
    passed = np.zeros((h, w), bool)
    err = np.zeros(h, np.float32)
    for x in range(w):
        c = cov[:, x]
        v = c + err
        ok = (c >= 1.0) | ((c > 0.0) & (v >= cutoff + jitter[:, x]))
        passed[:, x] = ok
        err = np.clip(np.where(c > 0.0, v - ok, err), -1.0, 1.0)
    _settle_count(passed, cov, jitter, err)
    out = cov.copy()
    out[passed & (cov < cutoff)] = np.float32(1.0)
    out[~passed & (cov >= cutoff)] = np.float32(max(cutoff - 2.0 / 255.0, 0.0))
    return out


def _settle_count(passed: np.ndarray, cov: np.ndarray, jitter: np.ndarray, row_err: np.ndarray) -> None:
    """Make ``passed`` (H, W) bool pass round(cov.sum()) texels, in place, where the count went
    short or over: ``row_err`` (H,) is what each row's error diffusion left unspent (> 0: short).
    Texels short are passed one a row at a time, in the rows that left the most unspent first, in
    each row its failed partly covered texel of highest coverage (ties: the lower dither
    threshold); a surplus is taken back the same way from the rows most over, their passed partly
    covered texels of lowest coverage. Row by row, not the image's highest-coverage texels: those
    sit on the edges of dense regions, and a deficit from the sparse rows (a grass's blade tips)
    then moved there; the coverage-fraction mips kept the sum but not where it was (a strip of
    strands seen at 4x distance kept 0.969 of its coverage that way, tests/render/test_coverage.py)."""
    part = (cov > 0.0) & (cov < 1.0)
    gap = int(round(float(cov.sum(dtype=np.float64)))) - int(passed.sum())
    if gap == 0:
        return
    w = cov.shape[1]
    c, jt = cov.ravel(), jitter.ravel()
    if gap > 0:
        idx = np.flatnonzero(part & ~passed)
        row_key, tex1, tex2 = -row_err, -c[idx], jt[idx]
    else:
        idx = np.flatnonzero(part & passed)
        row_key, tex1, tex2 = row_err, c[idx], -jt[idx]
    if idx.size == 0:
        return
    rows = idx // w
    o = np.lexsort((tex2, tex1, rows))  # by row, then the texel preference within the row
    starts = np.flatnonzero(np.r_[True, np.diff(rows[o]) != 0])
    rank = np.arange(o.size) - np.repeat(starts, np.diff(np.r_[starts, o.size]))
    pick = np.lexsort((tex2[o], tex1[o], row_key[rows[o]], rank))[:abs(gap)]
    np.put(passed, idx[o][pick], gap > 0)


def coverage_fraction_levels(alpha0: np.ndarray, cutoff: float, levels: int,
                             inside: np.ndarray | None = None) -> list[np.ndarray]:
    """(H, W) level-0 alpha -> ``levels`` alpha images: level 0 unchanged, level l the fraction of
    its 2^l x 2^l footprint where level 0 passes ``cutoff`` (box means of the mask, ceil halving
    like every chain here). float32 in [0, 1].

    ``inside`` (H, W) bool: the texels the surface maps (its UV islands); the fraction is then
    counted over the inside texels of each footprint only, and a coarse texel with none of them
    is push-pull filled from its neighbours (bilinear filtering next to an island reads it). A
    leaf mapping a strip of a texture keeps the strip's coverage at any distance instead of
    averaging in what lies around the strip."""
    a0 = np.asarray(alpha0, np.float32)
    out = [a0]
    cov = (a0 >= np.float32(cutoff)).astype(np.float32)
    if inside is None:
        for _ in range(1, levels):
            h, w = cov.shape
            cov = box_sum(cov) * np.float32(1.0 / _child_count(h, w))
            out.append(cov)
        return out
    den = np.asarray(inside, bool).astype(np.float32)
    num = cov * den
    for _ in range(1, levels):
        num, den = box_sum(num), box_sum(den)  # counts over the footprint (exact below 2**24)
        known = den > 0
        frac = num / np.maximum(den, np.float32(1.0))
        if not known.all():
            frac = push_pull(frac[..., None], known)[..., 0]
        out.append(frac.astype(np.float32))
    return out
