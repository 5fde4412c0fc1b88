"""The translucent card (2 SH bands cannot express a leaf that transmits about as much as it
reflects)."""
from __future__ import annotations

import time

import numpy as np
from pipeline import sh
from pipeline.model import DEFAULT_LEAF_REFLECTANCE, DEFAULT_LEAF_TRANSMITTANCE, Material, Plant
from pipeline.transfer.stage import TransferSettings, compute_transfer



def translucent_card(bands_list=(2, 3, 4, 5), ref_bands: int = 8, samples: int = 4096,
                     angles: int = 91) -> dict:
    """One two-sided leaf card (default leaf material, transmittance ~ reflectance) in the XY
    plane, normal +Z, relit by a directional light at angle theta from +n (0 = front lit, 180 =
    back lit), through the pipeline's own transfer. Response = the transfer reconstructed in the
    light direction (the renderer's sun term); per band count, the relative RMS over theta
    (sin-weighted: the whole sphere) against the reference bands and against the exact
    (max(0,cos) + r max(0,-cos)) / pi, and the front response at normal vs grazing light."""

    rho = np.array(DEFAULT_LEAF_REFLECTANCE, np.float32)
    tau = np.array(DEFAULT_LEAF_TRANSMITTANCE, np.float32)
    mat = Material("leaf", role="leaf", double_sided=True, reflectance=rho, transmittance=tau)
    pos = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)
    card = Plant("card", pos, faces, uvs, np.zeros(2, np.int32), [mat],
                 double_sided=np.ones(2, bool), leaf_id=np.zeros(2, np.int32))
    theta = np.linspace(0.0, np.pi, angles)
    dirs = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    ratio = (tau / rho).astype(np.float64)
    cos = np.cos(theta)[:, None]
    exact_front = (np.maximum(cos, 0) + ratio[None] * np.maximum(-cos, 0)) / np.pi
    exact_back = (np.maximum(-cos, 0) + ratio[None] * np.maximum(cos, 0)) / np.pi
    w = np.sin(theta) + 1e-12

    def response(b, s):
        t0 = time.perf_counter()
        tr = compute_transfer(card, TransferSettings(samples=s, bands=b, translucency=True,
                                                     two_sided=True, bounces=0, seed=3))
        secs = time.perf_counter() - t0
        c = np.asarray(tr.coeffs, np.float64).mean(0)  # (S, K, C): the 4 corners agree
        if c.shape[1] == 1:
            c = np.repeat(c, 3, axis=1)
        y = sh.sh_basis(dirs, b)  # (A, C)
        return np.einsum("ac,skc->sak", y, c), secs  # (S, A, K)

    ref, _ = response(ref_bands, samples * 4)

    def rel(x, r):
        ww = w[None, :, None]  # x, r: (sides, angles, channels)
        return float(np.sqrt(np.sum(ww * (x - r) ** 2) / np.sum(ww * r ** 2)))

    rows = []
    curves = {"theta_deg": np.degrees(theta).tolist(), "exact_front_green": exact_front[:, 1].tolist(),
              "exact_back_green": exact_back[:, 1].tolist(),
              f"bands_{ref_bands}_front_green": ref[0, :, 1].tolist(),
              f"bands_{ref_bands}_back_green": ref[1, :, 1].tolist()}
    i90 = int(np.argmin(np.abs(theta - np.pi / 2)))
    for b in list(bands_list) + [ref_bands]:
        r, secs = (ref, 0.0) if b == ref_bands else response(b, samples)
        front, back = r[0], r[1]
        rows.append({
            "bands": b, "coefficients": b * b, "seconds": secs,
            "rel_rms_vs_reference": rel(r, ref),
            "rel_rms_vs_exact": rel(r, np.stack([exact_front, exact_back])),
            # green: transmittance/reflectance ~ 1.08, the case NOTES.md names
            "front_normal_green": float(front[0, 1]), "front_grazing_green": float(front[i90, 1]),
            "front_backlit_green": float(front[-1, 1]),
            "directional_swing_green": float((front[:, 1].max() - front[:, 1].min()) /
                                             (exact_front[:, 1].max() - exact_front[:, 1].min())),
        })
        curves[f"bands_{b}_front_green"] = front[:, 1].tolist()
        curves[f"bands_{b}_back_green"] = back[:, 1].tolist()
    return {"ratio_transmit_reflect": ratio.tolist(), "samples": samples, "reference_bands": ref_bands,
            "exact_front_normal_green": float(exact_front[0, 1]),
            "exact_front_grazing_green": float(exact_front[i90, 1]),
            "exact_front_backlit_green": float(exact_front[-1, 1]),
            "rows": rows, "curves": curves}
