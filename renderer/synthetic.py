"""Hand-made artifacts for renderer tests and benchmarks: plants of a few leaf cards with an
exact analytic transfer, a one-billboard-per-card cloud, and a small baked atlas.

A flat card of unoccluded diffuse material has the exact transfer
    front: rho * cos+(n) / pi + tau * cos+(-n) / pi,   back: the same with n -> -n,
(reflectance rho and transmittance tau relative to the base colour; cos+ = clamped cosine), so
its billboard (the card itself) and its original mesh must render identically: the baseline the
renderer is checked against.
"""
from __future__ import annotations

import numpy as np

from pipeline.bake.lod_chain import bake_lod_chain
from pipeline.bake.stage import BakeSettings
from pipeline.cluster.stage import ClusterSettings
from pipeline.color import linear_to_srgb, srgb_to_linear
from pipeline.leaf_model import transmission_ratio
from pipeline.model import (BOUNCE_COEFFS, SUN_CHANNELS, Atlas, AtlasPlacement, BakedTextures, Billboard, normal_moments,
                            BillboardCloud, Material, Plant, Transfer)
from pipeline.sh import clamped_cosine_coeffs
from renderer.scene import prototype_from_artifacts
from renderer.sky_sh import Lighting, constant_lighting


def leaf_texture(size: int = 32, color=(60, 140, 40), shape: str = "ellipse") -> np.ndarray:
    """(size, size, 4) uint8 sRGB leaf: an ellipse (alpha 255 inside, 0 out) or a full square."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size * 2 - 1
    img = np.zeros((size, size, 4), np.uint8)
    img[..., :3] = color
    if shape == "square":
        img[..., 3] = 255
    else:
        img[..., 3] = np.where(x * x / 0.55 + y * y / 0.95 <= 1.0, 255, 0)
        img[..., 1] = np.clip(color[1] * (0.85 + 0.15 * (1 - np.abs(x))), 0, 255).astype(np.uint8)
    return img


def card_frames(centres, normals, ups) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    up = np.asarray(ups, np.float64).reshape(-1, 3)
    v = up - (up * n).sum(1, keepdims=True) * n
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    u = np.cross(v, n)
    return n, u, v


def card_plant(centres, normals, ups, sizes, texture=None, name="cards",
               double_sided=True, alpha_mode="MASK", translucency: float = 0.0) -> Plant:
    """A Plant of rectangular cards: card i is centred at centres[i], faces normals[i], its
    v axis along ups[i] (projected), sizes[i] = (width, height). 4 vertices, 2 faces each. The
    leaf material's transmittance is ``translucency`` x its reflectance (tau / rho)."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    n, u, v = card_frames(c, normals, ups)
    s = np.broadcast_to(np.asarray(sizes, np.float64), (len(c), 2))
    o = c - 0.5 * s[:, :1] * u - 0.5 * s[:, 1:] * v
    pos = np.stack([o, o + s[:, :1] * u, o + s[:, :1] * u + s[:, 1:] * v, o + s[:, 1:] * v], 1)
    base = np.arange(len(c))[:, None] * 4
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    cuv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    uvs = np.tile(np.stack([cuv[[0, 1, 2]], cuv[[0, 2, 3]]])[None], (len(c), 1, 1, 1)).reshape(-1, 3, 2)
    tex = leaf_texture() if texture is None else texture
    mat = Material("leaf", texture=tex, alpha_mode=alpha_mode, alpha_cutoff=0.5,
                   double_sided=double_sided, role="leaf")
    mat.transmittance = (float(translucency) * np.asarray(mat.reflectance, np.float64)).astype(np.float32)
    plant = Plant(name, pos.reshape(-1, 3), faces.astype(np.int32), uvs,
                  np.zeros(len(faces), np.int32), [mat])
    plant.leaf_id = np.repeat(np.arange(len(c), dtype=np.int32), 2)
    return plant


def lobe_transfer(plant: Plant, bands: int = 3, translucency: float = 0.0, visibility=1.0,
                  channels: int = 3, sides: int = 2) -> Transfer:
    """Exact transfer of unoccluded flat cards (module docstring), times ``visibility`` (scalar
    or (V,) per vertex) to fake occlusion; translucency = tau / rho."""
    fn = plant.face_normals()
    vn = np.zeros_like(plant.positions)
    vn[plant.faces[:, 0]] = fn
    vn[plant.faces[:, 1]] = fn
    vn[plant.faces[:, 2]] = fn
    front = np.stack([clamped_cosine_coeffs(n, bands) for n in vn])
    back = np.stack([clamped_cosine_coeffs(-n, bands) for n in vn])
    s0 = front + translucency * back
    s1 = back + translucency * front
    co = np.stack([s0, s1], 1)[:, :sides]  # (V, S, C)
    co = co * np.broadcast_to(np.asarray(visibility, np.float64), (len(vn),))[:, None, None]
    co = np.repeat(co[:, :, None, :], channels, axis=2).astype(np.float32)
    effects = (["shadowing"] if np.any(np.asarray(visibility) < 1) else []) + (["translucency"] if translucency > 0 else [])
    return Transfer(co, bands, effects, samples=0, backend="analytic")


def card_cloud(plant: Plant) -> BillboardCloud:
    """One billboard per card (cards are consecutive face pairs, as card_plant makes them)."""
    bbs = []
    for i in range(plant.n_faces // 2):
        q = plant.positions[plant.faces[2 * i]]
        o, p1, p2 = q[0], q[1], q[2]
        u = p1 - o
        v = p2 - p1
        su, sv = np.linalg.norm(u), np.linalg.norm(v)
        n = np.cross(u, v)
        n /= np.linalg.norm(n)
        bbs.append(Billboard(n, float(n @ o), o.copy(), u / su, v / sv, np.array([su, sv]),
                             np.array([2 * i, 2 * i + 1], np.int32), 0.0, 1.0))
    return BillboardCloud(bbs, np.zeros(0, np.int32), None, 0.0, {"billboards": len(bbs)})


def bake_cards(plant: Plant, transfer: Transfer, cloud: BillboardCloud, texels: int = 32,
               gutter: int = 4, levels: int | None = None) -> BakedTextures:
    """A square-cell atlas: colour = the leaf texture, SH = the card's transfer at each texel
    (bilinear in the card's 4 vertex values), mips by coverage-weighted averaging."""
    nb = len(cloud.billboards)
    cols = int(np.ceil(np.sqrt(nb)))
    rows = int(np.ceil(nb / cols))
    cell = texels + 2 * gutter
    w = 1 << int(np.ceil(np.log2(cols * cell)))
    h = 1 << int(np.ceil(np.log2(rows * cell)))
    _, s, k, c = transfer.coeffs.shape
    color = np.zeros((h, w, 4), np.float32)
    sh = np.zeros((s, h, w, k * c), np.float32)
    tex = plant.materials[0].texture
    from PIL import Image

    leaf = np.asarray(Image.fromarray(tex).resize((texels, texels), Image.BILINEAR), np.float32) / 255
    placements = []
    t = (np.arange(texels) + 0.5) / texels
    for i, b in enumerate(cloud.billboards):
        r, q = divmod(i, cols)
        x, y = q * cell + gutter, r * cell + gutter
        placements.append(AtlasPlacement(0, x, y, texels, texels))
        # colour dilated into the gutter too (bilinear filtering at the card edge reads it)
        color[y - gutter:y + texels + gutter, x - gutter:x + texels + gutter] = np.pad(
            leaf, ((gutter, gutter), (gutter, gutter), (0, 0)), mode="edge")
        vid = plant.faces[b.faces[0]]
        vid = [vid[0], vid[1], vid[2], plant.faces[b.faces[1]][2]]  # (0,0) (1,0) (1,1) (0,1)
        tv = transfer.coeffs[vid].reshape(4, s, k * c)
        uu, vv = np.meshgrid(t, t[::-1])  # image rows go down, v goes up
        wts = np.stack([(1 - uu) * (1 - vv), uu * (1 - vv), uu * vv, (1 - uu) * vv], -1)
        block = np.einsum("hwq,qsc->shwc", wts, tv)
        # the cell and its gutter hold the same coefficients (dilation under empty texels)
        sh[:, y - gutter:y + texels + gutter, x - gutter:x + texels + gutter] = np.pad(
            block, ((0, 0), (gutter, gutter), (gutter, gutter), (0, 0)), mode="edge")
    # mips as the real bake makes them (pipeline.bake.mips): coverage-weighted, push-pull filled,
    # coverage-preserving alpha
    from pipeline.bake.mips import build_mip_chain

    lin = srgb_to_linear(color[..., :3])
    sun = card_sun(plant, transfer, cloud, placements, (h, w), gutter)
    alphas, _, chains = build_mip_chain(color[..., 3], [lin] + [sh[i] for i in range(s)] + sun, cutoff=0.5)
    color_m = [np.concatenate([linear_to_srgb(c), a[..., None]], 2).astype(np.float32) for c, a in zip(chains[0], alphas)]
    sh_m = chains[1:1 + s]
    sun_m = [[x[..., :SUN_CHANNELS] for x in ch] for ch in chains[1 + s:]]
    bounce_m = [[x[..., SUN_CHANNELS:] for x in ch] for ch in chains[1 + s:]]
    if levels is not None:
        color_m = color_m[:levels]
        sh_m = [m[:levels] for m in sh_m]
        sun_m = [m[:levels] for m in sun_m]
        bounce_m = [m[:levels] for m in bounce_m]
    # the bake's layout: the bounce chain from the SH chain's level 1 on (model.Atlas)
    atlas = Atlas(color_m, sh_m, coverage_threshold=0.5, sun=sun_m,
                  bounce=[m[1:] if len(m) > 1 else m for m in bounce_m])
    return BakedTextures([atlas], placements, texels / float(np.max(cloud.billboards[0].size)),
                         transfer.bands, s, k, gutter)


def card_sun(plant: Plant, transfer: Transfer, cloud: BillboardCloud, placements, size, gutter: int) -> list[np.ndarray]:
    """Per side (H, W, SUN_CHANNELS + K*BOUNCE_COEFFS) level-0 images of the sun atlas (model.Atlas
    sun and bounce) of one-card billboards: the card's normal toward the viewer's side, the
    leaf material's ratio, the normal's moment (one normal: n n^T), the transfer's bounce part bilinear in the card's corners (zero
    without one), over each cell and its gutter."""
    h, w = size
    _, s, k, _ = transfer.coeffs.shape
    ratio = transmission_ratio(plant.materials[0], "translucency" in transfer.effects)
    bounce = transfer.bounce if transfer.bounce is not None else np.zeros((plant.n_vertices, s, k, BOUNCE_COEFFS))
    out = np.zeros((s, h, w, SUN_CHANNELS + k * BOUNCE_COEFFS), np.float32)
    for b, pl in zip(cloud.billboards, placements):
        vid = plant.faces[b.faces[0]]
        vid = [vid[0], vid[1], vid[2], plant.faces[b.faces[1]][2]]
        t = (np.arange(pl.w) + 0.5) / pl.w
        uu, vv = np.meshgrid(t, t[::-1])
        wts = np.stack([(1 - uu) * (1 - vv), uu * (1 - vv), uu * vv, (1 - uu) * vv], -1)
        block = np.einsum("hwq,qsc->shwc", wts, np.asarray(bounce, np.float64)[vid].reshape(4, s, -1))
        ys, xs = slice(pl.y - gutter, pl.y + pl.h + gutter), slice(pl.x - gutter, pl.x + pl.w + gutter)
        for side in range(s):
            nrm = np.asarray(b.normal) * (1.0 if side == 0 else -1.0)
            out[side, ys, xs, :3] = nrm
            out[side, ys, xs, 3:6] = ratio
            out[side, ys, xs, 6:SUN_CHANNELS] = normal_moments(nrm)
            out[side, ys, xs, SUN_CHANNELS:] = np.pad(block[side], ((gutter, gutter), (gutter, gutter), (0, 0)), mode="edge")
    return [out[i] for i in range(s)]


def card_asset(centres, normals, ups, sizes, bands=3, translucency=0.0, visibility=1.0,
               channels=3, texture=None, texels=32, name="cards"):
    """(plant, transfer, cloud, baked) of hand-made cards."""
    plant = card_plant(centres, normals, ups, sizes, texture=texture, name=name, translucency=translucency)
    tr = lobe_transfer(plant, bands, translucency, visibility, channels)
    cloud = card_cloud(plant)
    return plant, tr, cloud, bake_cards(plant, tr, cloud, texels)


def bush(n_cards: int = 24, seed: int = 0, radius: float = 0.5, height: float = 1.0, bands=3,
         translucency: float = 0.8):
    """A small bush of random leaf cards with a stem-less crown, transfer darkened toward the
    crown centre (fake self-occlusion): a stand-in plant for forest tests and benchmarks."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_cards, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rr = radius * rng.uniform(0.3, 1.0, n_cards) ** (1 / 3)
    centres = d * rr[:, None] * np.array([1.0, 0.8, 1.0]) + [0, height * 0.55, 0]
    normals = d + rng.normal(scale=0.4, size=(n_cards, 3))
    ups = np.tile([0, 1.0, 0], (n_cards, 1)) + rng.normal(scale=0.3, size=(n_cards, 3))
    size = radius * 0.45
    plant = card_plant(centres, normals, ups, (size, size * 1.3), name=f"bush{seed}", translucency=translucency)
    vis = np.repeat(0.45 + 0.55 * (rr / radius), 4)
    tr = lobe_transfer(plant, bands, translucency, vis, 3)
    cloud = card_cloud(plant)
    return plant, tr, cloud, bake_cards(plant, tr, cloud, 32)


def subdivide_cards(plant: Plant, transfer: Transfer, n: int) -> tuple[Plant, Transfer]:
    """Each card of ``card_plant`` as an n x n grid (2 n^2 triangles), transfer bilinear in its
    corners: a heavy "original" mesh for render benchmarks (billboards stay one quad per card)."""
    cards = plant.n_faces // 2
    g = (np.arange(n + 1) / n)
    uu, vv = np.meshgrid(g, g)
    w = np.stack([(1 - uu) * (1 - vv), uu * (1 - vv), uu * vv, (1 - uu) * vv], -1).reshape(-1, 4)
    corner = plant.positions.reshape(cards, 4, 3)
    pos = np.einsum("gq,cqd->cgd", w, corner).reshape(-1, 3)
    co = transfer.coeffs.reshape(cards, 4, -1)
    coeffs = np.einsum("gq,cqk->cgk", w, co).reshape((-1,) + transfer.coeffs.shape[1:])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    quad = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    faces = (quad[None] + (np.arange(cards) * (n + 1) ** 2)[:, None, None]).reshape(-1, 3)
    uvg = np.stack([uu, vv], -1).reshape(-1, 2)
    uvs = np.tile(uvg[quad][None], (cards, 1, 1, 1)).reshape(-1, 3, 2).astype(np.float32)
    dense = Plant(plant.name + "_dense", pos, faces.astype(np.int32), uvs,
                  np.zeros(len(faces), np.int32), plant.materials)
    return dense, Transfer(coeffs.astype(np.float32), transfer.bands, transfer.effects, 0,
                           backend="analytic")


def lod_bush(n_cards: int = 60, seed: int = 0, subdivide: int = 0, name: str | None = None):
    """A Prototype of ``bush`` with a full level-of-detail chain: original (cards, optionally
    subdivided n x n into a heavy mesh), the one-card-per-leaf cloud, and the coarser clouds
    clustered and baked from the same transfer by the real stages (pipeline.bake.lod_chain)."""
    pl, tr, cl, bk = bush(n_cards, seed=seed)
    chain = bake_lod_chain(pl, tr, cl, ClusterSettings(), BakeSettings(target_texels=1 << 16))
    orig, otr = subdivide_cards(pl, tr, subdivide) if subdivide > 1 else (pl, tr)
    proto = prototype_from_artifacts(pl, tr, cl, bk, name=name or f"lod_bush{seed}",
                                     coarse=[(c, b) for _, c, b in chain])
    if subdivide > 1:  # the heavy original: the same cards as an n x n grid each
        dense = prototype_from_artifacts(orig, otr, cl, bk)
        proto.original_meshes, proto.transfers[0] = dense.original_meshes, dense.transfers[0]
    return proto


def sun_lighting(direction, sun: float = 100.0, sky: float = 0.5) -> Lighting:
    """A constant sky of radiance ``sky`` plus a sun of perpendicular irradiance ``sun`` (klux
    units of the renderer) from ``direction`` (3,), normalised."""
    lt = constant_lighting(sky)
    d = np.asarray(direction, float)
    lt.sun_direction = d / np.linalg.norm(d)
    lt.sun_irradiance = np.full(3, float(sun))
    return lt
