"""Sun mode ``direct`` against closed forms: an unoccluded flat card under a sun alone reflects
c E max(0, n.s) / pi and transmits c E r max(0, -n.s) / pi exactly, in both levels of detail;
the ``transfer`` mode's T(w_sun) from 3 SH bands overshoots the same card by 4.25/4 at normal
incidence (the clamped cosine's band-limited value), which is what the direct mode removes."""
import numpy as np
import pytest

from pipeline.color import srgb_to_linear
from renderer.camera import Camera, look_at, perspective
from renderer.render import RenderSettings
from renderer.scene import Scene, prototype_from_artifacts
from renderer.synthetic import card_asset, leaf_texture, sun_lighting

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
