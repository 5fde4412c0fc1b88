"""Vectorised CPU rasteriser: a billboard's faces projected into its texel rectangle.

Each billboard becomes a *cell* of ``cell_w x cell_h`` texels: the billboard rectangle (the
*content*, ``w x h`` texels) plus ``pad`` texels of empty margin on every side (the atlas gutter;
faces that stick out of the rectangle by rounding still land there). Every texel holds
``ss x ss`` supersamples. Per sample the rasteriser keeps two surfaces, each with a depth test
along the billboard normal (depth ``d = dot(p - origin, normal)``):

* ``front``: the opaque surface nearest the plane's *front* side (largest d), what a viewer in front
  of the billboard sees first;
* ``back``: the opaque surface nearest the *back* side (smallest d), what a viewer behind sees.

"Opaque" means the fragment passes the material's alpha test (``texture alpha * base alpha >=
alpha_cutoff`` for MASK and BLEND materials; BLEND is treated as a cut-out at its cutoff) -- the
same rule the transfer stage uses for its rays. Every face is rasterised whichever way it faces
(leaf cards are seen from both sides). Samples are stored texel-major: sample ``t * ss*ss + s`` is
sub-sample ``s = sy*ss + sx`` of texel ``t = row * cell_w + col`` (row 0 = top of the cell).

Texture lookups are nearest-texel with repeat wrapping; ``sample_material`` returns linear RGB
(sRGB-decoded texture times the linear base colour) and alpha.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.color import SRGB_TO_LINEAR_LUT
from pipeline.model import Billboard, Material, Plant, texel_lookup



@dataclass
class CellGrid:
    """Texel layout of one billboard's cell (see module docstring). All sizes in texels."""

    w: int  # content (billboard rectangle) width
    h: int
    pad: int  # empty margin left of and above the content (at least as much right and below)
    ss: int  # supersamples per texel per axis
    cell_w: int = 0  # whole cell; 0 means w + 2 * pad
    cell_h: int = 0

    def __post_init__(self) -> None:
        self.cell_w = max(int(self.cell_w), self.w + 2 * self.pad)
        self.cell_h = max(int(self.cell_h), self.h + 2 * self.pad)

    @property
    def texels(self) -> int:
        return self.cell_w * self.cell_h


@dataclass
class SampleBuffer:
    """Visible surface per sample of one cell.

    face: (T, n) int32 plant face index or -1 (no opaque surface), n = ss*ss, T texels.
    bary: (T, n, 2) float32 barycentrics (b1, b2) of that face's corners 1 and 2 (b0 = 1-b1-b2).
    """

    face: np.ndarray
    bary: np.ndarray


_texel_lookup = texel_lookup


def material_alpha(mat: Material, uv: np.ndarray) -> np.ndarray:
    """(N,) float32 alpha used by the alpha test (texture alpha times base alpha)."""
    return mat.alpha_at(uv)


def sample_material(mat: Material, uv: np.ndarray) -> np.ndarray:
    """(N, 4) float32: linear RGB (decoded texture times base colour) and alpha at (N, 2) UVs."""
    out = np.empty((len(uv), 4), np.float32)
    out[:] = np.asarray(mat.base_color, np.float32)
    if mat.texture is not None:
        texel = _texel_lookup(mat.texture, uv)
        nc = texel.shape[1]
        if nc >= 3:
            out[:, :3] *= SRGB_TO_LINEAR_LUT[texel[:, :3]]
        else:  # grey (+ alpha) textures
            out[:, :3] *= SRGB_TO_LINEAR_LUT[texel[:, :1]]
        if nc in (2, 4):
            out[:, 3] *= texel[:, nc - 1].astype(np.float32) / 255.0
    return out


def project_faces(plant: Plant, bb: Billboard, faces: np.ndarray, grid: CellGrid):
    """Faces in cell sample coordinates.

    Returns X, Y (F, 3) float64 sample-grid coordinates (X right, Y down from the cell's top edge,
    samples centred at integer + 0.5) and D (F, 3) depth along the billboard normal in metres.
    """
    p = plant.positions[plant.faces[faces]] - np.asarray(bb.origin, np.float64)  # (F, 3, 3)
    u = p @ np.asarray(bb.axis_u, np.float64)
    v = p @ np.asarray(bb.axis_v, np.float64)
    d = p @ np.asarray(bb.normal, np.float64)
    su = max(float(bb.size[0]), 1e-12)
    sv = max(float(bb.size[1]), 1e-12)
    x = (u / su * grid.w + grid.pad) * grid.ss
    y = ((1.0 - v / sv) * grid.h + grid.pad) * grid.ss
    return x, y, d


def rasterize_billboard(
    plant: Plant,
    bb: Billboard,
    grid: CellGrid,
    faces: np.ndarray | None = None,
    max_fragments: int = 1 << 21,
    near_side: "NearSide | None" = None,
) -> tuple[np.ndarray, SampleBuffer, SampleBuffer]:
    """Rasterise ``faces`` (default ``bb.faces``) of ``plant`` into ``grid``.

    Scan conversion by spans: per (face, sample row) the x-interval where all three barycentrics
    are >= 0 is solved in closed form, so only samples inside a triangle become fragments. Work is
    chunked so that at most about ``max_fragments`` fragments are alive at once.
    Returns (texels, front, back): the (Tc,) indices of the cell texels with at least one opaque
    sample, and the front / back sample buffers of those texels only (Tc rows).

    ``near_side`` (see ``NearSide``): where a view's winner is a one-sided face turned away from
    that view, the nearest fragment of the given stand-in faces that faces the view and lies
    between it and the viewer takes its place (coverage still comes from ``faces`` alone).
    """
    faces = np.asarray(bb.faces if faces is None else faces, np.int64)
    own = _fragments(plant, bb, grid, faces, max_fragments)
    def alt(away_faces):
        # only the twigs of the winners turned away need stand-ins: rasterised when there are any
        extra = np.setdiff1d(near_side.stand_ins(away_faces), faces)
        return _fragments(plant, bb, grid, extra, max_fragments) if len(extra) else []

    alt = alt if near_side is not None else None
    return _depth_resolve(own, grid.ss * grid.ss, alt, near_side, np.asarray(bb.normal, np.float64))


def _fragments(plant: Plant, bb: Billboard, grid: CellGrid, faces: np.ndarray, max_fragments: int) -> list:
    """Opaque fragments of ``faces``: a list of chunks (sample id, depth, face, bary)."""
    ss = grid.ss
    nx_s, ny_s = grid.cell_w * ss, grid.cell_h * ss
    bufs: list[tuple] = []  # per chunk: (sample id, depth, face, bary) of opaque fragments
    if len(faces):
        X, Y, D = project_faces(plant, bb, faces, grid)
        # Barycentrics as affine functions of the sample position: b_k = A_k x + B_k y + C_k.
        e1x, e1y = X[:, 1] - X[:, 0], Y[:, 1] - Y[:, 0]
        e2x, e2y = X[:, 2] - X[:, 0], Y[:, 2] - Y[:, 0]
        det = e1x * e2y - e2x * e1y
        ok = np.abs(det) > 1e-9  # faces seen edge-on cover nothing
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        A1, B1 = e2y * inv, -e2x * inv
        A2, B2 = -e1y * inv, e1x * inv
        C1 = -(A1 * X[:, 0] + B1 * Y[:, 0])
        C2 = -(A2 * X[:, 0] + B2 * Y[:, 0])
        A = np.stack([-A1 - A2, A1, A2], 1)
        B = np.stack([-B1 - B2, B1, B2], 1)
        C = np.stack([1.0 - C1 - C2, C1, C2], 1)
        x0 = np.clip(np.ceil(X.min(1) - 0.5), 0, nx_s).astype(np.int64)
        x1 = np.clip(np.floor(X.max(1) - 0.5), -1, nx_s - 1).astype(np.int64)
        y0 = np.clip(np.ceil(Y.min(1) - 0.5), 0, ny_s).astype(np.int64)
        y1 = np.clip(np.floor(Y.max(1) - 0.5), -1, ny_s - 1).astype(np.int64)
        ok &= (x1 >= x0) & (y1 >= y0)
        idx = np.nonzero(ok)[0]
        ctx = _FaceContext(faces, X, D, A, B, C, x0, x1, plant, nx_s, ss, grid.cell_w)
        rows = y1[idx] - y0[idx] + 1
        width = x1[idx] - x0[idx] + 1
        # Chunks of faces whose bounding boxes hold at most ~max_fragments samples; a face bigger
        # than that is split into bands of rows.
        per_row_cap = max(1, max_fragments)
        start = 0
        while start < len(idx):
            est = np.cumsum(rows[start:] * width[start:])
            stop = start + max(1, int(np.searchsorted(est, max_fragments, side="right")))
            sel = idx[start:stop]
            if stop - start == 1 and est[0] > per_row_cap:
                band = max(1, per_row_cap // int(width[start]))
                for r0 in range(int(y0[sel[0]]), int(y1[sel[0]]) + 1, band):
                    r1 = min(int(y1[sel[0]]), r0 + band - 1)
                    _raster_rows(ctx, sel, np.array([r0]), np.array([r1]), bufs)
            else:
                _raster_rows(ctx, sel, y0[sel], y1[sel], bufs)
            start = stop
    return bufs


def _depth_resolve(frags: list[tuple], n: int, alt=None, near_side: "NearSide | None" = None,
                   normal: np.ndarray | None = None) -> tuple[np.ndarray, SampleBuffer, SampleBuffer]:
    """Keep per sample the fragment of largest depth (front) and of smallest depth (back); one
    stable sort by (sample, depth) gives both, ties resolved deterministically. With ``alt``
    (callable: faces -> their twigs' stand-in fragments, ``NearSide``) a winner that is a
    one-sided face turned away from its view gives way to the nearest stand-in fragment facing
    that view in front of it."""
    if not frags:
        return np.zeros(0, np.int64), SampleBuffer(np.zeros((0, n), np.int32), np.zeros((0, n, 2), np.float32)), \
            SampleBuffer(np.zeros((0, n), np.int32), np.zeros((0, n, 2), np.float32))
    sid, depth, face, bary = (np.concatenate(x) for x in zip(*frags))
    sid = sid.astype(np.int64, copy=False)
    order = np.lexsort((depth, sid))
    sid_s = sid[order]
    change = sid_s[1:] != sid_s[:-1]
    first = order[np.r_[True, change]]  # smallest depth per sample
    last = order[np.r_[change, True]]  # largest depth per sample
    usid = sid[first]
    texels, rank = np.unique(usid // n, return_inverse=True)
    sub = usid % n
    wins = [(face[last], bary[last], depth[last]), (face[first], bary[first], depth[first])]
    if alt is not None:
        away = [_away(near_side, wf, normal, view) for view, (wf, _, _) in enumerate(wins)]
        turned = np.unique(np.concatenate([wf[a] for (wf, _, _), a in zip(wins, away)]))
        extra = alt(turned) if len(turned) else []
        if extra:
            extra = tuple(np.concatenate(x) for x in zip(*extra))
            wins = [_near_side(usid, wd, wf, wb, a, extra, near_side, normal, view)
                    for view, ((wf, wb, wd), a) in enumerate(zip(wins, away))]
    out = []
    for wf, wb, _ in wins:
        f = np.full((len(texels), n), -1, np.int32)
        b = np.zeros((len(texels), n, 2), np.float32)
        f[rank, sub] = wf
        b[rank, sub] = wb
        out.append(SampleBuffer(f, b))
    return texels.astype(np.int64), out[0], out[1]


def _away(near_side, wface, normal, view) -> np.ndarray:
    """(N,) bool: winners that are one-sided faces turned away from ``view`` (0 front, 1 back)."""
    sign = 1.0 if view == 0 else -1.0
    return near_side.one_sided[wface] & ((near_side.face_normals[wface] @ normal) * sign < 0.0)


def _near_side(usid, wdepth, wface, wbary, away, extra, near_side, normal, view):
    """Winners (one per sample ``usid``, sorted) after the near-side rule of ``_depth_resolve``."""
    if not away.any():
        return wface, wbary, wdepth
    sign = 1.0 if view == 0 else -1.0
    asid, adepth, aface, abary = extra
    asid = asid.astype(np.int64, copy=False)
    keep = (near_side.face_normals[aface] @ normal) * sign >= 0.0
    asid, adepth, aface, abary = asid[keep], adepth[keep], aface[keep], abary[keep]
    if not len(asid):
        return wface, wbary, wdepth
    # nearest to the viewer per sample: largest depth for the front view, smallest for the back
    order = np.lexsort((adepth * sign, asid))
    s_sorted = asid[order]
    best = order[np.r_[s_sorted[1:] != s_sorted[:-1], True]]
    bsid = asid[best]
    pos = np.minimum(np.searchsorted(bsid, usid), len(bsid) - 1)
    hit = away & (bsid[pos] == usid)
    hit &= (adepth[best[pos]] - wdepth) * sign >= 0.0
    return (np.where(hit, aface[best[pos]], wface), np.where(hit[:, None], abary[best[pos]], wbary),
            np.where(hit, adepth[best[pos]], wdepth))


# vertex rings around a billboard's one-sided faces searched for their twig's near side
NEAR_SIDE_RINGS = 4


@dataclass
class NearSide:
    """Stand-ins for one-sided faces seen from behind (``rasterize_billboard(near_side=...)``).

    A one-sided face (bark: its back is inside the branch, its back transfer 0) is only ever seen
    from behind through the rest of its closed surface; when the billboard carries it but not that
    rest (the angle bound assigns a thin twig's sides to different planes), a viewer of the
    billboard would see the inside. The stand-ins are the one-sided faces that share a vertex with
    the billboard's one-sided faces through up to ``rings`` vertex rings (``NEAR_SIDE_RINGS``: the
    far half of a tube of up to 2 * rings + 1 sides reaches its near half): the twig's other
    sides, whose near fragment is what the original, depth-tested per pixel, shows there.

    one_sided: (F,) bool; face_normals: (F, 3) unit normals.
    """

    faces: np.ndarray  # (F, 3) vertex ids
    one_sided: np.ndarray
    face_normals: np.ndarray
    rings: int = NEAR_SIDE_RINGS
    _vf: tuple | None = None

    def stand_ins(self, faces: np.ndarray) -> np.ndarray:
        """(M,) one-sided faces within ``rings`` vertex rings of the one-sided ones of ``faces``
        (``faces`` included)."""
        own = faces[self.one_sided[faces]]
        if not len(own):
            return own
        if self._vf is None:
            fid = np.repeat(np.arange(len(self.faces)), 3)
            v = self.faces.ravel()
            order = np.argsort(v, kind="stable")
            start = np.searchsorted(v[order], np.arange(int(v.max()) + 2))
            self._vf = (fid[order], start)
        vf, start = self._vf
        ring = own
        for _ in range(self.rings):
            verts = np.unique(self.faces[ring])
            lo, hi = start[verts], start[verts + 1]
            n = hi - lo
            idx = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(int(n.sum()))
            grown = np.unique(vf[idx])
            grown = grown[self.one_sided[grown]]
            if len(grown) == len(ring):
                break
            ring = grown
        return ring


@dataclass
class _FaceContext:
    faces: np.ndarray
    X: np.ndarray
    D: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    x1: np.ndarray
    plant: Plant
    nx_s: int
    ss: int
    cell_w: int
    opaque_masks: dict = field(default_factory=dict)


def _raster_rows(ctx: _FaceContext, sel: np.ndarray, ry0: np.ndarray, ry1: np.ndarray, bufs) -> None:
    """Fragments of faces ``sel`` on sample rows ry0..ry1 (per face), depth-tested into bufs."""
    nrow = ry1 - ry0 + 1
    pf = np.repeat(sel, nrow)  # billboard-local face of each (face, row) pair
    py = (np.arange(int(nrow.sum())) - np.repeat(np.cumsum(nrow) - nrow, nrow) + np.repeat(ry0, nrow))
    yc = py + 0.5
    # Span of x where every b_k = A_k x + (B_k y + C_k) >= -eps.
    A = ctx.A[pf]
    R = ctx.B[pf] * yc[:, None] + ctx.C[pf]
    eps = 1e-7
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = (-eps - R) / A
    lo = np.where(A > 0, bound, -np.inf).max(1)
    hi = np.where(A < 0, bound, np.inf).min(1)
    flat_out = ((A == 0) & (R < -eps)).any(1)
    sx0 = np.maximum(np.ceil(lo - 0.5), ctx.x0[pf])
    sx1 = np.minimum(np.floor(hi - 0.5), ctx.x1[pf])
    n = np.where(flat_out | ~(sx1 >= sx0), 0, sx1 - sx0 + 1).astype(np.int64)
    total = int(n.sum())
    if total == 0:
        return
    keep = n > 0
    pf, py, R, A, n = pf[keep], py[keep], R[keep], A[keep], n[keep]
    sx0 = sx0[keep].astype(np.int64)
    # Everything a fragment needs is affine along its span: value(x0 + k) = base + k * slope,
    # with per-(face, row) base (float64, then float32) and per-face slope.
    bary0 = A * (sx0 + 0.5)[:, None] + R  # (P, 3) barycentrics at each span's first sample
    plant = ctx.plant
    gf = ctx.faces[pf]
    off = (np.arange(total) - np.repeat(np.cumsum(n) - n, n)).astype(np.float32)
    pair = np.repeat(np.arange(len(n)), n)
    mats_p = plant.face_material[gf]
    keep = np.ones(total, bool)
    used = np.unique(mats_p)
    tested = [int(m) for m in used if plant.materials[int(m)].alpha_tested]
    if tested:
        uvk = plant.uvs[gf].astype(np.float64)  # (P, 3, 2)
        base = np.einsum("pk,pkc->pc", bary0, uvk).astype(np.float32)
        slope = np.einsum("pk,pkc->pc", A, uvk).astype(np.float32)
    for m in tested:
        rows = np.nonzero((mats_p == m)[pair])[0] if len(used) > 1 else slice(None)
        pp = pair[rows]
        u = base[pp, 0] + slope[pp, 0] * off[rows]
        v = base[pp, 1] + slope[pp, 1] * off[rows]
        keep[rows] = _opaque_lookup(ctx, int(m), u, v)
    frag = np.nonzero(keep)[0] if not keep.all() else np.arange(total)
    if not len(frag):
        return
    pp, of = pair[frag], off[frag]
    b1 = bary0[pp, 1].astype(np.float32) + A[pp, 1].astype(np.float32) * of
    b2 = bary0[pp, 2].astype(np.float32) + A[pp, 2].astype(np.float32) * of
    Dp = ctx.D[pf]
    d_base = np.einsum("pk,pk->p", bary0, Dp)
    d_slope = np.einsum("pk,pk->p", A, Dp)
    depth = (d_base[pp] + d_slope[pp] * of).astype(np.float32)
    sx = sx0[pp] + of.astype(np.int64)
    sy = py[pp]
    gface = gf[pp]
    ss = ctx.ss
    sid = ((sy // ss) * ctx.cell_w + (sx // ss)) * (ss * ss) + (sy % ss) * ss + (sx % ss)
    sid_dtype = np.int32 if ctx.nx_s * (int(sy.max()) + 1) < 2**31 else np.int64
    bufs.append((sid.astype(sid_dtype), depth, gface.astype(np.int32), np.stack([b1, b2], 1)))


def _opaque_lookup(ctx: "_FaceContext", m: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Alpha test of material m at UVs: nearest texel of a cached boolean opacity mask."""
    mask = ctx.opaque_masks.get(m)
    if mask is None:
        mat = ctx.plant.materials[m]
        tex = mat.texture
        alpha = tex[..., -1] if tex.shape[2] in (2, 4) else np.full(tex.shape[:2], 255, np.uint8)
        mask = (alpha.astype(np.float32) / 255.0 * float(mat.base_color[3]) >= float(mat.alpha_cutoff)).ravel()
        ctx.opaque_masks[m] = mask = (mask, tex.shape[0], tex.shape[1])
    flat, th, tw = mask
    col = np.minimum(((u - np.floor(u)) * tw).astype(np.int64), tw - 1)
    row = np.minimum(((1.0 - (v - np.floor(v))) * th).astype(np.int64), th - 1)
    return flat[row * tw + col]
