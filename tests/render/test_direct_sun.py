"""Sun mode ``direct`` against closed forms: an unoccluded flat card under a sun alone reflects
c E max(0, n.s) / pi and transmits c E r max(0, -n.s) / pi exactly, in both levels of detail;
the ``transfer`` mode's T(w_sun) from 3 SH bands overshoots the same card by 4.25/4 at normal
incidence (the clamped cosine's band-limited value), which is what the direct mode removes."""
import copy

import numpy as np
import pytest

from pipeline.color import srgb_to_linear
from renderer.camera import Camera, look_at, perspective
from renderer.render import RenderSettings
from renderer.scene import Scene, prototype_from_artifacts
from renderer.synthetic import card_asset, card_plant, leaf_texture, sun_lighting

RGB = (180, 120, 90)
BASE = srgb_to_linear(np.array(RGB, np.float64) / 255.0)
E = 100.0
RATIO = 0.5


@pytest.fixture(scope="module")
def card():
    """One 1 m card at the origin facing +Z, tau/rho = RATIO, its front seen from +Z."""
    proto = prototype_from_artifacts(*card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0),
                                                 translucency=RATIO, texture=leaf_texture(32, RGB, "square")))
    assert proto.sun_split
    cam = Camera(look_at([0, 0, 3.0], [0, 0, 0]), perspective(20, 1, 0.5, 10), np.array([0, 0, 3.0]), 0.5, 10, 20, 1)
    return proto, cam


def _radiance(renderer, proto, cam, sun_dir, lod, mode):
    st = RenderSettings(64, 64, lod=lod, background=False, sun_mode=mode, shadows=False)
    res = renderer.render(Scene([proto], [np.eye(4)[None]]), sun_lighting(sun_dir, sun=E, sky=0.0), cam, st)
    px = res.linear[24:40, 24:40]
    assert np.all(px[..., 3] > 0.999)
    return px[..., :3].reshape(-1, 3).mean(0)


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_direct_sun_on_a_card_is_the_closed_form(renderer, card, lod):
    proto, cam = card
    front = _radiance(renderer, proto, cam, [0, 0, 1], lod, "direct")
    assert np.allclose(front, BASE * E / np.pi, rtol=0.01), (front, BASE * E / np.pi)
    s = np.array([0.0, 0.6, -0.8])  # from behind: light through the leaf
    through = _radiance(renderer, proto, cam, s, lod, "direct")
    want = BASE * E * RATIO * 0.8 / np.pi
    assert np.allclose(through, want, rtol=0.01), (through, want)
    # the transfer mode reads the same light from 3 SH bands of A + r B: at normal incidence the
    # clamped cosine's bands 0-2 give (1 + 2 + 5/4) / (4 pi) for A and (1 - 2 + 5/4) / (4 pi) for B
    band_limited = _radiance(renderer, proto, cam, [0, 0, 1], lod, "transfer")
    assert np.allclose(band_limited / front, (4.25 + 0.25 * RATIO) / 4, rtol=0.01), (band_limited, front)


def test_billboards_read_their_own_sun_table_as_the_bake_writes_it(renderer):
    """A card whose atlas carries a sun table of distinct values per direction (the same at every
    texel): under a sun between the table's directions, the direct sun is scaled by the table
    read there by pipeline.bake.sun_table.read_table (the shader's own_sun is the same rule)."""
    from pipeline.bake.sun_table import read_table
    from pipeline.model import SUN_TABLE_DIRECTIONS

    plant, tr, cloud, baked = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0),
                                         texture=leaf_texture(32, RGB, "square"))
    table = 0.15 + 0.8 * np.random.default_rng(4).random(SUN_TABLE_DIRECTIONS)
    cam = Camera(look_at([0, 0, 3.0], [0, 0, 0]), perspective(20, 1, 0.5, 10), np.array([0, 0, 3.0]), 0.5, 10, 20, 1)
    plain = prototype_from_artifacts(plant, tr, cloud, copy.deepcopy(baked))
    atlas = baked.atlases[0]
    assert atlas.sun_visibility is None
    atlas.sun_visibility = [[np.broadcast_to(table, lv.shape[:2] + (SUN_TABLE_DIRECTIONS,)).astype(np.float32)
                             for lv in chain] for chain in atlas.bounce]
    shaded = prototype_from_artifacts(plant, tr, cloud, baked)
    for s in ([0.35, 0.45, 0.8], [-0.6, 0.2, 0.75], [0.05, 0.9, 0.4]):
        s = np.asarray(s) / np.linalg.norm(s)
        ratio = _radiance(renderer, shaded, cam, s, "billboards", "direct") / \
            _radiance(renderer, plain, cam, s, "billboards", "direct")
        assert np.allclose(ratio, read_table(table, s), rtol=0.01), (s, ratio, read_table(table, s))
    # the original LoD has no table: its direct sun is unchanged
    assert np.allclose(_radiance(renderer, shaded, cam, s, "original", "direct"),
                       _radiance(renderer, plain, cam, s, "original", "direct"), rtol=1e-4)


def test_billboards_scale_their_table_by_its_gain_at_the_cameras_angle_to_the_sun(renderer):
    """With Atlas.sun_gain the table toward the sun is multiplied by the gain read at the angle
    between the camera and the sun (pipeline.bake.sun_gain.gain_at, the shader's gain_at) and
    capped at 1; the original LoD is unchanged."""
    from pipeline.bake.sun_gain import gain_at
    from pipeline.bake.sun_table import read_table
    from pipeline.model import SUN_GAIN_BINS, SUN_TABLE_DIRECTIONS

    plant, tr, cloud, baked = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0),
                                         texture=leaf_texture(32, RGB, "square"))
    table = 0.2 + 0.5 * np.random.default_rng(5).random(SUN_TABLE_DIRECTIONS)
    eye = np.array([0, 0, 3.0])
    cam = Camera(look_at(eye, [0, 0, 0]), perspective(20, 1, 0.5, 10), eye, 0.5, 10, 20, 1)
    plain = prototype_from_artifacts(plant, tr, cloud, copy.deepcopy(baked))
    atlas = baked.atlases[0]
    atlas.sun_visibility = [[np.broadcast_to(table, lv.shape[:2] + (SUN_TABLE_DIRECTIONS,)).astype(np.float32)
                             for lv in chain] for chain in atlas.bounce]
    atlas.sun_gain = np.linspace(2.2, 0.6, SUN_GAIN_BINS).astype(np.float32)
    shaded = prototype_from_artifacts(plant, tr, cloud, baked)
    for s in ([0.35, 0.45, 0.8], [-0.6, 0.2, 0.75], [0.05, 0.9, 0.4]):
        s = np.asarray(s) / np.linalg.norm(s)
        ratio = _radiance(renderer, shaded, cam, s, "billboards", "direct") / \
            _radiance(renderer, plain, cam, s, "billboards", "direct")
        g = gain_at(atlas.sun_gain, np.degrees(np.arccos(s @ (eye / np.linalg.norm(eye)))))
        want = min(1.0, read_table(table, s) * g)
        assert abs(g - 1.0) > 0.1  # the gain moves it
        assert np.allclose(ratio, want, rtol=0.015), (s, ratio, want, g)
    assert np.allclose(_radiance(renderer, shaded, cam, s, "original", "direct"),
                       _radiance(renderer, plain, cam, s, "original", "direct"), rtol=1e-4)


def corrugated_sheet(strips: int = 128, tilt_deg: float = 30.0):
    """A 1 x 1 m sheet of ``strips`` strips along x, each tilted +-tilt about z (a zigzag facing
    +Y), strips narrower than a texel; one horizontal billboard carries them all."""
    from pipeline.model import Billboard, BillboardCloud, Plant

    w = 1.0 / strips
    h = w * np.tan(np.radians(tilt_deg))
    pos, faces, uvs = [], [], []
    for i in range(strips):
        x0, x1 = -0.5 + i * w, -0.5 + (i + 1) * w
        ya, yb = (0.0, h) if i % 2 == 0 else (h, 0.0)
        q = np.array([[x0, ya, -0.5], [x1, yb, -0.5], [x1, yb, 0.5], [x0, ya, 0.5]])
        b = 4 * i
        pos.append(q)
        faces += [[b, b + 2, b + 1], [b, b + 3, b + 2]]
        uv = np.column_stack([q[:, 0] + 0.5, q[:, 2] + 0.5]).astype(np.float32)
        uvs += [uv[[0, 2, 1]], uv[[0, 3, 2]]]
    leaf = card_plant([[0, 0, 0]], [[0, 1, 0]], [[0, 0, -1]], (1.0, 1.0),
                      texture=leaf_texture(32, RGB, "square")).materials[0]
    plant = Plant("sheet", np.concatenate(pos), np.asarray(faces, np.int32), np.asarray(uvs, np.float32),
                  np.zeros(len(faces), np.int32), [leaf])
    plant.leaf_id = np.repeat(np.arange(strips, dtype=np.int32), 2)
    bb = Billboard(np.array([0.0, 1.0, 0.0]), h / 2, np.array([-0.5, h / 2, 0.5]), np.array([1.0, 0, 0]),
                   np.array([0, 0, -1.0]), np.array([1.0, 1.0]), np.arange(len(faces), dtype=np.int32), h / 2, 1.0)
    return plant, BillboardCloud([bb], np.zeros(0, np.int32), None, h, {"billboards": 1})


def test_billboards_light_a_texel_of_tilted_leaves_by_their_mean_cosine(renderer):
    """Under a sun at the zenith every strip of the corrugated sheet gets E cos 30 / pi. The
    billboard's texels each mix strips of both tilts, whose mean normal has length cos 30: read
    as is it gives the same light; renormalised it read 1 / cos 30 = 1.15 of it."""
    from pipeline.bake.stage import BakeSettings, bake_textures
    from renderer.synthetic import lobe_transfer

    plant, cloud = corrugated_sheet()
    tr = lobe_transfer(plant, 3)
    proto = prototype_from_artifacts(plant, tr, cloud, bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32)))
    cam = Camera(look_at([0, 3.0, 0.0001], [0, 0, 0]), perspective(20, 1, 0.5, 10), np.array([0, 3.0, 0]), 0.5, 10, 20, 1)
    want = BASE * E * np.cos(np.radians(30.0)) / np.pi
    for lod in ("original", "billboards"):
        got = _radiance(renderer, proto, cam, [0, 1, 0], lod, "direct")
        assert np.allclose(got, want, rtol=0.02), (lod, got / want)


def test_billboards_light_leaves_either_side_of_the_terminator_by_their_spread(renderer):
    """Strips tilted +-60 degrees under a sun 45 degrees off the zenith across them: one tilt gets
    cos 15, the other faces away (cos 105 < 0, no translucency). Their mean normal (0, 0.5, 0)
    gives cos 45 / 2 = 0.354 where the strips get 0.483: 27 % short. With the normals' second
    moment the billboards light the texel as a normal distribution of n.s of that mean and
    variance (renderer/shaders/common.glsl, sun_direct_spread): 0.461 on this two-valued
    worst case (4.6 % short; 0.2-0.4 % on the pine's and the oak's texels,
    docs/renderer.md), the original LoD the strips themselves."""
    from pipeline.bake.stage import BakeSettings, bake_textures
    from renderer.synthetic import lobe_transfer

    plant, cloud = corrugated_sheet(64, tilt_deg=60.0)  # two strips a texel
    assert np.allclose([m.transmittance for m in plant.materials], 0)  # no light through the strips
    tr = lobe_transfer(plant, 3)
    proto = prototype_from_artifacts(plant, tr, cloud, bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32)))
    cam = Camera(look_at([0, 3.0, 0.0001], [0, 0, 0]), perspective(20, 1, 0.5, 10), np.array([0, 3.0, 0]), 0.5, 10, 20, 1)
    s = np.array([np.sin(np.radians(45.0)), np.cos(np.radians(45.0)), 0.0])
    exact = BASE * E * 0.5 * np.cos(np.radians(15.0)) / np.pi
    original = _radiance(renderer, proto, cam, s, "original", "direct")
    assert np.allclose(original, exact, rtol=0.02), original / exact
    ratio = _radiance(renderer, proto, cam, s, "billboards", "direct") / exact
    assert np.all((ratio > 0.94) & (ratio < 1.0)), ratio  # the mean normal's rule: 0.732
