"""Render-time leaf/bark material overrides on a baked asset (``render --material``).

Without interreflection the bake's two-sided transfer of a point is (pipeline/transfer.py)

    T_f = A + r B,   T_b = B + r A,     r_k = transmittance_k / reflectance_k

(A: light arriving on the front hemisphere, B: on the back). A new ratio r' therefore remixes
exactly, per channel:

    T'_f = (T_f (1 - r r') + T_b (r' - r)) / (1 - r^2),   T'_b likewise with f and b swapped.

Per-vertex transfer (original LoD, bark mesh) uses each vertex's ratio as the bake formed it (area
weighted over the adjacent faces); the SH atlases of the billboards do not store a material per
texel, so they get the ratio of the billboards' leaf material. A reflectance (leaf) or albedo
(bark) override also scales the base colour by new / old. Refused (SettingsError, "re-bake with
--material instead") where the remix does not hold: transfer with interreflection bounces,
one-sided transfer, or |1 - r^2| < 0.05 (ill-conditioned).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from pipeline.color import linear_to_srgb, srgb_to_linear
from pipeline.errors import SettingsError
from pipeline.model import Atlas, BakedTextures, BillboardCloud, Material, Plant, Transfer
from pipeline.load.dispatch import apply_optical_overrides

ILL_CONDITIONED = 0.05  # |1 - r^2| below this: the front and back transfer are nearly equal
_REBAKE = "re-bake with --material instead"


def remix_ratio(front: np.ndarray, back: np.ndarray, r_old, r_new) -> tuple[np.ndarray, np.ndarray]:
    """Front/back transfer baked at ratio ``r_old`` -> the same at ``r_new``.

    front, back: (..., K, C); r_old, r_new broadcast to (..., K). Channels whose ratio does not
    change are returned unchanged (bit for bit). Returns float32 (front', back')."""
    f = np.asarray(front, np.float64)
    b = np.asarray(back, np.float64)
    shape = f.shape[:-1]
    r = np.broadcast_to(np.asarray(r_old, np.float64), shape)[..., None]
    rn = np.broadcast_to(np.asarray(r_new, np.float64), shape)[..., None]
    denom = 1.0 - r * r
    changed = (r != rn)
    safe = np.where(changed, denom, 1.0)
    nf = (f * (1.0 - r * rn) + b * (rn - r)) / safe
    nb = (b * (1.0 - r * rn) + f * (rn - r)) / safe
    nf = np.where(changed, nf, f)
    nb = np.where(changed, nb, b)
    return nf.astype(np.float32), nb.astype(np.float32)


def overridden_material(m: Material, overrides: dict[str, dict[str, Any]]) -> Material:
    """A copy of ``m`` with the role-wide, then per-name reflectance/transmittance/albedo
    overrides applied (same rules as pipeline.load.dispatch)."""
    out = dataclasses.replace(m, reflectance=np.array(m.reflectance, np.float32),
                              transmittance=np.array(m.transmittance, np.float32),
                              base_color=np.array(m.base_color, np.float32))
    for ov in (overrides.get(m.role, {}), overrides.get(m.name, {})):
        unknown = set(ov) - {"reflectance", "transmittance", "albedo"}
        if unknown:
            raise SettingsError(f"material override {m.name!r}: cannot change {sorted(unknown)} at render time; "
                                f"{_REBAKE}")
        apply_optical_overrides(out, ov)
    if np.any(out.reflectance + out.transmittance > 1.0):
        raise SettingsError(f"material {m.name!r}: reflectance + transmittance exceeds 1")
    return out


def material_ratio(m: Material, translucency: bool) -> np.ndarray:
    """(3,) tau/rho exactly as pipeline.transfer.prepare_scene forms it (0 for bark / off)."""
    if m.role == "leaf" and m.translucent and translucency:
        rho = np.maximum(np.asarray(m.reflectance, np.float64), 1e-4)
        return np.clip(np.asarray(m.transmittance, np.float64) / rho, 0.0, 100.0)
    return np.zeros(3)


def vertex_ratio(positions, faces, face_material, mat_ratio: np.ndarray) -> np.ndarray:
    """(V, 3) per-vertex ratio: area-weighted mean over adjacent faces (as the bake does)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1)
    fr = mat_ratio[np.asarray(face_material, np.int64)] * area[:, None]
    num = np.zeros((len(p), 3))
    den = np.zeros(len(p))
    for j in range(3):
        np.add.at(num, f[:, j], fr)
        np.add.at(den, f[:, j], area)
    return np.divide(num, den[:, None], out=np.zeros_like(num), where=den[:, None] > 0)


def _remix_block(coeffs: np.ndarray, r_old: np.ndarray, r_new: np.ndarray, k_out: int) -> np.ndarray:
    """(V, 2, K, C) block (K -> k_out) at per-vertex ratios (V, 3) -> remixed (V, 2, k_out, C)."""
    c = np.asarray(coeffs, np.float32)
    if c.shape[2] != k_out:
        c = np.repeat(c, k_out, axis=2)
    ro, rn = (r_old[:, :1], r_new[:, :1]) if k_out == 1 else (r_old, r_new)
    f, b = remix_ratio(c[:, 0], c[:, 1], ro, rn)
    return np.stack([f, b], axis=1)


def _srgb_scale(level: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """sRGB-encoded RGBA level with its linear colour scaled (clipped to [0, 1])."""

    out = np.array(level, np.float32, copy=True)
    out[..., :3] = linear_to_srgb(np.clip(srgb_to_linear(out[..., :3]) * scale, 0.0, 1.0))
    return out


def _check_remix(r_old: np.ndarray, r_new: np.ndarray, what: str) -> None:
    changed = np.abs(r_new - r_old) > 0
    bad = changed & (np.abs(1.0 - r_old ** 2) < ILL_CONDITIONED)
    if bad.any():
        k = int(np.nonzero(bad.any(axis=tuple(range(bad.ndim - 1))))[0][0])
        ro = float(r_old[bad].flat[0])
        raise SettingsError(f"{what}: baked translucency ratio {ro:.3f} in channel {'RGB'[k]} makes the remix "
                            f"ill-conditioned (|1 - r^2| < {ILL_CONDITIONED}); {_REBAKE}")


def apply_material_overrides(plant: Plant, transfer: Transfer, cloud: BillboardCloud, baked: BakedTextures,
                             overrides: dict[str, dict[str, Any]] | None):
    """(plant, transfer, cloud, baked) with ``overrides`` (LoadSettings.material_overrides
    format, keys reflectance/transmittance/albedo) applied to transfer, atlases and base colours.
    New artifacts are returned; the inputs are not modified. Also returns an info dict."""
    if not overrides:
        return plant, transfer, cloud, baked, {}
    names = {m.name for m in plant.materials} | {"leaf", "bark"}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise SettingsError(f"--material: no material {unknown[0]!r} in the asset "
                            f"(materials: {', '.join(m.name for m in plant.materials)})")
    translucency = "translucency" in transfer.effects
    new_mats = [overridden_material(m, overrides) for m in plant.materials]
    ratio_old = np.stack([material_ratio(m, translucency) for m in plant.materials]) if plant.materials \
        else np.zeros((0, 3))
    ratio_new = np.stack([material_ratio(n, translucency or "transmittance" in {**overrides.get(n.role, {}),
                                                                              **overrides.get(n.name, {})})
                          for n in new_mats]) if new_mats else np.zeros((0, 3))
    used = np.unique(np.asarray(plant.face_material, np.int64))
    ratio_changes = bool(np.any(np.abs(ratio_new[used] - ratio_old[used]) > 0))
    colour_scale = np.stack([np.asarray(n.reflectance, np.float64) / np.maximum(np.asarray(m.reflectance, np.float64), 1e-4)
                             for m, n in zip(plant.materials, new_mats)]) if new_mats else np.zeros((0, 3))
    colour_changes = bool(np.any(np.abs(colour_scale[used] - 1.0) > 1e-7))
    if "interreflection" in transfer.effects and (ratio_changes or colour_changes):
        raise SettingsError(f"the asset's transfer includes interreflection bounces, which the material "
                            f"remix cannot change; {_REBAKE}")
    if ratio_changes and transfer.sides < 2:
        raise SettingsError(f"the asset's transfer is one-sided (no back-side transfer to remix); {_REBAKE}")
    info: dict[str, Any] = {"material_overrides": overrides, "warnings": []}

    # base colours: reflectance / albedo new over old
    for n, s in zip(new_mats, colour_scale):
        n.base_color[:3] = (np.asarray(n.base_color[:3], np.float64) * s).astype(np.float32)
    new_plant = dataclasses.replace(plant, materials=new_mats)
    if not ratio_changes and not colour_changes:
        return new_plant, transfer, cloud, baked, info

    k_old = transfer.channels
    per_channel = bool(np.any(np.abs(ratio_new[used] - ratio_new[used][:, :1]) > 0))
    k_out = 3 if (k_old == 3 or per_channel) else 1

    new_transfer, new_cloud = transfer, cloud
    if ratio_changes or k_out != k_old:
        rv_old = vertex_ratio(plant.positions, plant.faces, plant.face_material, ratio_old)
        rv_new = vertex_ratio(plant.positions, plant.faces, plant.face_material, ratio_new)
        _check_remix(rv_old[:, :k_out], rv_new[:, :k_out], "original mesh")
        new_transfer = dataclasses.replace(transfer, coeffs=_remix_block(transfer.coeffs, rv_old, rv_new, k_out),
                                           stats={**transfer.stats, "material_remix": True})
        bm = cloud.bark_mesh
        if bm is not None and bm.coeffs is not None and len(bm.faces):
            bo = vertex_ratio(bm.positions, bm.faces, bm.face_material, ratio_old)
            bn = vertex_ratio(bm.positions, bm.faces, bm.face_material, ratio_new)
            _check_remix(bo[:, :k_out], bn[:, :k_out], "bark mesh")
            coeffs = np.asarray(bm.coeffs, np.float32)
            if coeffs.shape[1] == 2:
                coeffs = _remix_block(coeffs, bo, bn, k_out)
            elif coeffs.shape[2] != k_out:
                coeffs = np.repeat(coeffs, k_out, axis=2)
            new_cloud = dataclasses.replace(cloud, bark_mesh=dataclasses.replace(bm, coeffs=coeffs))

    # billboards: the leaf material that covers most of the billboards' faces
    fm = np.asarray(plant.face_material, np.int64)
    bb_faces = np.concatenate([np.asarray(b.faces, np.int64) for b in cloud.billboards]) \
        if cloud.billboards else np.zeros(0, np.int64)
    bb_mats = fm[bb_faces]
    leaf_ids = [i for i in np.unique(bb_mats) if plant.materials[i].role == "leaf"]
    atlases = baked.atlases
    if leaf_ids:
        counts = [int(np.count_nonzero(bb_mats == i)) for i in leaf_ids]
        li = leaf_ids[int(np.argmax(counts))]
        others = [i for i in leaf_ids if i != li and (np.any(ratio_old[i] != ratio_old[li])
                                                       or np.any(ratio_new[i] != ratio_new[li])
                                                       or np.any(colour_scale[i] != colour_scale[li]))]
        if others:
            info["warnings"].append(
                f"billboard atlases hold several leaf materials with different overrides; "
                f"used {plant.materials[li].name!r} for all of them")
        ro, rn, cs = ratio_old[li], ratio_new[li], colour_scale[li]
        if np.any(ro != rn):
            _check_remix(ro[None, :k_out], rn[None, :k_out], f"billboards ({plant.materials[li].name})")
        atlases = [_remix_atlas(a, ro, rn, cs, k_old, k_out, transfer.bands ** 2) for a in baked.atlases]
    elif k_out != k_old:
        atlases = [_remix_atlas(a, np.zeros(3), np.zeros(3), np.ones(3), k_old, k_out, transfer.bands ** 2)
                   for a in baked.atlases]
    new_baked = dataclasses.replace(baked, atlases=atlases, channels=k_out)
    info["channels"] = k_out
    return new_plant, new_transfer, new_cloud, new_baked, info


def _remix_atlas(a: Atlas, r_old: np.ndarray, r_new: np.ndarray, colour_scale: np.ndarray,
                 k_old: int, k_out: int, n_coeffs: int) -> Atlas:
    """One atlas's SH levels remixed (K*C channels, k-major) and colour levels scaled."""
    sh = a.sh
    if k_out != k_old or np.any(r_old != r_new):
        ro, rn = (r_old, r_new) if k_out == 3 else (r_old[:1], r_new[:1])
        sides = []
        for side in a.sh:
            lv = []
            for level in side:
                x = np.asarray(level, np.float32).reshape(level.shape[:2] + (k_old, n_coeffs))
                if k_out != k_old:
                    x = np.repeat(x, k_out, axis=2)
                lv.append(x)
            sides.append(lv)
        if len(sides) == 2 and np.any(r_old != r_new):
            for li in range(len(sides[0])):
                sides[0][li], sides[1][li] = remix_ratio(sides[0][li], sides[1][li], ro, rn)
        sh = [[x.reshape(x.shape[:2] + (k_out * n_coeffs,)).astype(np.float32) for x in side] for side in sides]
    color, color_back = a.color, a.color_back
    if np.any(np.abs(colour_scale - 1.0) > 1e-7):
        color = [_srgb_scale(c, colour_scale) for c in a.color]
        if a.color_back is not None:
            color_back = [_srgb_scale(c, colour_scale) for c in a.color_back]
    sun, bounce = a.sun, a.bounce
    if sun is not None and np.any(r_old != r_new):  # the direct sun's ratio: the new one (same rule)
        sun = [[np.concatenate([lv[..., :3], np.broadcast_to(np.asarray(r_new, np.float32), lv.shape[:2] + (3,)),
                                lv[..., 6:]], -1)
                for lv in side] for side in sun]  # normal, ratio, the normals' moment (model.Atlas)
    if bounce is not None and k_out != k_old:  # no interreflection to remix (refused above): zeros
        bounce = [[np.repeat(lv.reshape(lv.shape[:2] + (k_old, -1)), k_out, axis=2).reshape(lv.shape[:2] + (-1,))
                   for lv in side] for side in bounce]
    return dataclasses.replace(a, sh=sh, color=color, color_back=color_back, sun=sun, bounce=bounce)
