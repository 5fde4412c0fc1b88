"""The original LoD's cut-out colour keeps its mean at every distance (renderer/gpu.py
PREMULTIPLIED_FROM, shaders/mesh.frag): levels >= 1 of an alpha-tested texture hold colour x
covered fraction, so that a filtered fetch averages what is drawn. Oracle: the texture's own
mean over the texels its cut keeps (the card seen face-on under a constant sky with an
unoccluded transfer draws that colour times the sky, per covered pixel)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.color import srgb_to_linear
from renderer.camera import orbit_camera
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import bake_cards, card_cloud, card_plant, lobe_transfer

N = 256
BLOCK = 8


def blocks_texture() -> np.ndarray:
    """(N, N, 4) uint8: a checkerboard of BLOCK-texel blocks, dense dark ones (every texel
    kept) beside sparse bright ones (one kept column in four): neighbouring coarse texels
    differ in both colour and coverage, as a needle twig's dense axis and open tips do."""
    y, x = np.mgrid[0:N, 0:N]
    dense = ((x // BLOCK + y // BLOCK) % 2) == 0
    tex = np.zeros((N, N, 4), np.uint8)
    tex[dense] = (40, 60, 30, 255)
    strand = ~dense & (x % 4 == 0)
    tex[strand] = (235, 240, 200, 255)
    return tex


def kept_mean(tex: np.ndarray) -> float:
    keep = tex[..., 3] >= 128
    lin = srgb_to_linear(tex[..., :3][keep].astype(np.float64) / 255.0)
    return float(lin.mean())


def card_scene():
    tex = blocks_texture()
    plant = card_plant([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0), texture=tex)
    tr = lobe_transfer(plant, 3, 0.0, 1.0, 3)
    cloud = card_cloud(plant)
    return single_asset_scene(prototype_from_artifacts(plant, tr, cloud, bake_cards(plant, tr, cloud, 32))), tex


def per_covered(renderer, sc, size: int, dist: float) -> float:
    cam = orbit_camera(sc.bounds(), 0.0, 0.0, dist, 40, 1.0)
    x = renderer.render(sc, constant_lighting(1.0), cam,
                        RenderSettings(size, size, lod="original", background=False)).linear
    return float(x[..., :3].mean(-1).sum() / x[..., 3].sum())


SIZES = (32, 64, 128, 256)  # the card ~15-120 px wide: levels ~1-4 of its 256 texels


def test_a_cut_out_card_keeps_its_colour_at_every_distance(renderer):
    sc, tex = card_scene()
    want = kept_mean(tex)
    got = [per_covered(renderer, sc, s, 1.6) for s in SIZES]
    # measured 0.172-0.175 against 0.173; with straight levels 0.24-0.35
    assert all(g == pytest.approx(want, rel=0.03) for g in got), (got, want)


def test_straight_colour_would_brighten_it(renderer, monkeypatch):
    # the same card with its levels straight (the chain before): the sparse bright blocks'
    # colour weighs as much as the dense dark ones' wherever the fetch blends two texels
    import renderer.gpu as gpu

    monkeypatch.setattr(gpu, "premultiplied_levels", lambda part: False)
    sc, tex = card_scene()
    far = max(per_covered(renderer, sc, s, 1.6) for s in SIZES)
    assert far > 1.3 * kept_mean(tex), far
