"""The colour weighted by the light its samples receive (pipeline.bake.lit_color), and the
original LoD's colour mips averaged over the texels the cut keeps (renderer.gpu).

Oracle for the bake: a closed form. A billboard of thin strips, narrower than a texel, alternating
a bright, well-lit surface and a dark, shadowed one (two materials, two transfers): every texel
mixes them, and what the plant shows per unit area is the mean of the products,
``(c_A T_A + c_B T_B) / 2``. The renderer shades a texel as colour x SH, so at every level the
atlas's colour x SH DC must give that mean; the plain mean colour gives the product of the means
(a third less here), so the test can fail.

Oracle for the renderer's mips: a brute-force box mean, per footprint, of the linear colour of
the texels whose alpha passes the cut."""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.color import srgb_to_linear
from pipeline.model import Billboard, BillboardCloud, Material, Plant, Transfer
from renderer.gpu import _material_levels

C_A, C_B = 0.9, 0.2  # linear grey colours of the two strip sets
T_A, T_B = 1.0, 0.1  # their transfer DC
TRUTH = 0.5 * (C_A * T_A + C_B * T_B)
PLAIN = 0.5 * (C_A + C_B) * 0.5 * (T_A + T_B)


def striped_plant(strips: int = 128, size: float = 1.0):
    """``strips`` vertical strips in the plane z = 0 filling [0, size]^2, alternating materials."""
    w = size / strips
    pos, faces, mats = [], [], []
    for i in range(strips):
        x0, x1 = i * w, (i + 1) * w
        b = len(pos)
        pos += [[x0, 0, 0], [x1, 0, 0], [x1, size, 0], [x0, size, 0]]
        faces += [[b, b + 1, b + 2], [b, b + 2, b + 3]]
        mats += [i % 2, i % 2]
    ma = Material("bright", base_color=np.array([C_A, C_A, C_A, 1.0], np.float32), role="leaf")
    mb = Material("dark", base_color=np.array([C_B, C_B, C_B, 1.0], np.float32), role="leaf")
    faces = np.asarray(faces, np.int32)
    plant = Plant("strips", np.asarray(pos, np.float64), faces, np.zeros((len(faces), 3, 2), np.float32),
                  np.asarray(mats, np.int32), [ma, mb])
    coeffs = np.zeros((len(pos), 1, 3, 9), np.float32)
    vmat = np.repeat(np.arange(strips) % 2, 4)
    coeffs[:, 0, :, 0] = np.where(vmat == 0, T_A, T_B)[:, None]
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([size, size]), np.arange(len(faces), dtype=np.int32),
                   0.0, 1.0)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, 0.02)
    return plant, Transfer(coeffs, 3, ["shadowing"], samples=0, backend="analytic"), cloud


def _interior_mean(baked, level: int) -> float:
    """Mean of colour (linear) x SH DC over the texels of ``level`` inside the billboard."""
    a, p = baked.atlases[0], baked.placements[0]
    off = len(a.color) - len(a.sh[0])
    s = 1 << level
    x0, y0 = -(-p.x // s) + 1, -(-p.y // s) + 1
    x1, y1 = (p.x + p.w) // s - 1, (p.y + p.h) // s - 1
    assert x1 > x0 and y1 > y0, "the level keeps an interior"
    col = srgb_to_linear(np.asarray(a.color[level], np.float64)[y0:y1, x0:x1, :3])
    dc = np.asarray(a.sh[0][level - off], np.float64)[y0:y1, x0:x1][..., [0, 9, 18]]
    return float((col * dc).mean())


@pytest.mark.parametrize("sh_scale", [1, 2])
def test_colour_times_sh_keeps_the_mean_of_the_products(sh_scale):
    plant, tr, cloud = striped_plant()
    st = dict(texels_per_meter=64, mip_levels=3, full_chain=True, sh_scale=sh_scale, transfer_fill_radius=None)
    lit = bake_textures(plant, tr, cloud, BakeSettings(**st))
    plain = bake_textures(plant, tr, cloud, BakeSettings(lit_color=False, **st))
    # levels up to 2: the per-billboard chain; level 3 on: the atlas-wide tail
    for level in (sh_scale - 1, 2, 3, 4):
        assert _interior_mean(lit, level) == pytest.approx(TRUTH, rel=0.02), level
        assert _interior_mean(plain, level) == pytest.approx(PLAIN, rel=0.03), level
    # the stored colour stays a colour of the plant: between the two surfaces' colours
    c = srgb_to_linear(np.asarray(lit.atlases[0].color[0], np.float64)[..., :3])
    inside = np.asarray(lit.atlases[0].color[0])[..., 3] >= 0.5
    assert c[inside].min() >= C_B - 0.01 and c[inside].max() <= C_A + 0.01


def test_an_unlit_texel_keeps_its_plain_colour():
    """Both transfers 0 (dark to the sky, lit by the sun alone): the plain mean colour."""
    plant, tr, cloud = striped_plant()
    tr.coeffs[:] = 0.0
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64, mip_levels=3))
    a, p = baked.atlases[0], baked.placements[0]
    col = srgb_to_linear(np.asarray(a.color[0], np.float64)[p.y + 1:p.y + p.h - 1, p.x + 1:p.x + p.w - 1, :3])
    assert col.mean() == pytest.approx(0.5 * (C_A + C_B), rel=0.02)


def test_original_colour_mips_average_the_cut_texels():
    """A dark opaque core with a bright soft fringe below the cut: the fringe is not drawn, so it
    must not brighten the coarser levels (the soft-alpha weighting did)."""
    n = 64
    tex = np.zeros((n, n, 4), np.uint8)
    tex[..., :3] = 40
    tex[16:48, 16:48, 3] = 255  # the core, kept by the cut
    fringe = np.zeros((n, n), bool)
    fringe[12:52, 12:52] = True
    fringe[16:48, 16:48] = False
    tex[fringe, :3], tex[fringe, 3] = 250, 100  # alpha 0.39 < 0.5: cut away
    levels = _material_levels(tex, alpha_test=True, cutoff=0.5)
    lin = srgb_to_linear(tex[..., :3].astype(np.float64) / 255.0)
    keep = tex[..., 3] >= 128
    for lev in (1, 2, 3):
        s = 1 << lev
        got = srgb_to_linear(levels[lev][..., :3].astype(np.float64) / 255.0)
        k = keep.reshape(n // s, s, n // s, s).sum((1, 3))
        want = (lin * keep[..., None]).reshape(n // s, s, n // s, s, 3).sum((1, 3)) / np.maximum(k, 1)[..., None]
        full = k > 0
        assert np.abs(got[full] - want[full]).max() < 0.01, lev


@pytest.mark.parametrize("back_color", ["never", "always"])
def test_an_empty_billboard_keeps_its_fallbacks(back_color):
    """A billboard with no opaque texel holds the documented fallbacks (grey colour, the mean
    transfer of its vertices): the colour weighting must scale the colour's fallback alone."""
    plant, tr, cloud = striped_plant(strips=8)
    for m in plant.materials:
        m.texture = np.zeros((4, 4, 4), np.uint8)  # fully transparent, alpha-tested
        m.alpha_mode = "MASK"
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64, mip_levels=3, sh_scale=1,
                                                         back_color=back_color))
    a = baked.atlases[0]
    want = tr.coeffs[:, 0].reshape(len(tr.coeffs), -1).mean(0)
    assert np.allclose(np.asarray(a.sh[0][0]).reshape(-1, want.size), want, atol=1e-5)
    assert np.allclose(srgb_to_linear(np.asarray(a.color[0], np.float64)[..., :3]), 0.18, atol=0.01)
