"""Small plants at one sample inside a multisampled frame (renderer/passes/one_sample.py):
which instances go there (closed form), that a field of them keeps its coverage and brightness
against the same frame drawn all at the MSAA rate (real GL), and that the copy's depth keeps a
small plant in front of a large one drawn after it."""
from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera, look_at, perspective
from renderer.passes.one_sample import one_sample_instances
from renderer.render import RenderSettings, Renderer
from renderer.scene import Scene, prototype_from_artifacts
from renderer.sky_sh import daylight_lighting
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def proto():
    return prototype_from_artifacts(*bush(24, seed=3), name="one_sample_bush")


@pytest.fixture(scope="module")
def renderer():
    r = Renderer()
    yield r
    r.release()


def _camera(eye, target, fov=40.0, far=200.0):
    eye = np.asarray(eye, float)
    return Camera(look_at(eye, np.asarray(target, float)), perspective(fov, 1.0, 0.05, far), eye, 0.05, far,
                  fov, 1.0)


def _translate(xyz, scale=1.0):
    m = np.eye(4)
    m[:3, :3] *= scale
    m[:3, 3] = xyz
    return m


def test_which_instances_closed_form():
    # radius 1 at distance 10, 90 degree fov, 500 rows: 50 px across
    c, r = np.array([[0.0, 0, -10], [0.0, 0, -30]]), np.array([1.0, 1.0])
    assert list(one_sample_instances(c, r, np.zeros(3), 90.0, 500, 51.0)) == [True, True]
    assert list(one_sample_instances(c, r, np.zeros(3), 90.0, 500, 49.0)) == [False, True]
    assert not one_sample_instances(c, r, np.zeros(3), 90.0, 500, 0.0).any()  # 0: none


def test_field_of_small_plants_keeps_coverage_and_brightness(proto, renderer):
    """400 bushes each 10-25 px across: the frame with all of them at one sample covers as many
    pixels and sends as much light (each within 3 %; measured 0.980 and 1.002 here, -1.7 % and
    -1.9 % from nearer, +0.2 % from further) as the frame drawn at MSAA 4x throughout, and is
    the frame drawn at one sample throughout; with the split off nothing is drawn at one
    sample."""
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20)), -1).reshape(-1, 2) * 1.6
    mats = np.stack([_translate([x - 15.2, 0.0, -z - 40.0]) for x, z in g])
    sc = Scene([proto], [mats])
    cam = _camera([0.0, 14.0, 0.0], [0.0, 0.0, -55.0])
    lt = daylight_lighting(time="10:00")
    out = {}
    for px in (0.0, 60.0):
        st = RenderSettings(256, 256, lod="billboards", background=False, sun_disk=False, msaa_pixels=px)
        out[px] = renderer.render(sc, lt, cam, st)
    assert out[0.0].stats["one_sample"] == 0
    assert out[60.0].stats["one_sample"] == out[60.0].stats["instances"] == 400
    a = {k: v.linear[..., 3] for k, v in out.items()}
    assert a[0.0].sum() > 2000  # the field covers a real part of the frame
    assert a[60.0].sum() / a[0.0].sum() == pytest.approx(1.0, abs=0.03)
    light = {k: float(v.linear[..., :3].sum()) for k, v in out.items()}  # black background
    assert light[60.0] / light[0.0] == pytest.approx(1.0, abs=0.03)
    one = renderer.render(sc, lt, cam, RenderSettings(256, 256, lod="billboards", background=False,
                                                      sun_disk=False, msaa=0))
    assert np.array_equal(one.linear, out[60.0].linear)
    # one sample: each pixel covered or not; MSAA 4x: fractions in between
    assert np.isin(np.unique(a[60.0]), [0.0, 1.0]).all()
    assert ((a[0.0] > 0.1) & (a[0.0] < 0.9)).sum() > 100


def test_small_plant_in_front_of_a_large_one_stays_in_front(proto, renderer):
    """A bush scaled to 1/10 (one-sample pass: its bounding sphere 41 px across) 2 m from the eye in front of a full-size
    one (MSAA pass, drawn after it: 69 px) 12 m away: where the small one is seen, the split frame shows it,
    as the frame drawn all at MSAA 4x does, not the large one behind."""
    cam = _camera([0.0, 0.55, 0.0], [0.0, 0.55, -12.0], fov=30.0)
    small = _translate([0.0, 0.55 - 0.55 * 0.1, -2.0], 0.1)
    large = _translate([0.0, 0.0, -12.0])
    lt = daylight_lighting(time="10:00")
    st = lambda px: RenderSettings(256, 256, lod="billboards", background=False, sun_disk=False, msaa_pixels=px)
    both = Scene([proto], [np.stack([small, large])])
    split = renderer.render(both, lt, cam, st(55.0))
    assert split.stats["one_sample"] == 1
    full = renderer.render(both, lt, cam, st(0.0))
    alone = {k: renderer.render(Scene([proto], [m[None]]), lt, cam, st(0.0)).linear
             for k, m in (("small", small), ("large", large))}
    seen = (alone["small"][..., 3] > 0.99) & (alone["large"][..., 3] > 0.99)  # both there: depth decides
    assert seen.sum() > 30
    d = lambda x, y: float(np.abs(x[seen, :3] - y[seen, :3]).mean())
    assert d(split.linear, full.linear) < 0.3 * d(alone["large"], alone["small"])


BLOCK = 2  # images compared as 2x2 block means


def test_dolly_through_the_one_sample_size_does_not_pop(proto, renderer):
    """One plant dollied from 80 to 20 px across (3 % steps, 192² frame) through the 40 px
    threshold. Coverage is summed alpha x distance² (independent of the size). The step where the
    plant moves to the one-sample pass is no pop:
    - its coverage change is within the one-sample steps' own spread (measured 3.3 %; steps after
      it up to 9.7 %, median 1 %);
    - the mean coverage on either side agrees within 3 % (measured -2.0 %);
    - the image (2x2 block means, premultiplied) changes by no more than the largest other step."""
    h, fov = 192, 40.0
    lt = daylight_lighting(time="10:00")
    sc = Scene([proto], [np.eye(4)[None]])
    sizes = np.geomspace(80.0, 20.0, 48)
    covs, imgs, ones = [], [], []
    for s in sizes:
        d = proto.radius * h / (s * np.tan(np.radians(fov) / 2))
        cam = _camera(proto.centre + d * np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0]),
                      proto.centre, fov=fov, far=4 * d)
        res = renderer.render(sc, lt, cam, RenderSettings(h, h, lod="billboards", background=False, sun_disk=False))
        covs.append(res.linear[..., 3].sum() * d * d)
        x = res.linear
        img = np.clip(x[..., :3], 0, None) * x[..., 3:]
        imgs.append(img[:h // BLOCK * BLOCK, :h // BLOCK * BLOCK].reshape(h // BLOCK, BLOCK, h // BLOCK, BLOCK, 3).mean((1, 3)))
        ones.append(res.stats["one_sample"])
    ones = np.array(ones)
    k = int(np.argmax(ones == 1))  # the first frame drawn at one sample
    assert ones[0] == 0 and ones[-1] == 1 and 0 < k < len(sizes) - 1 and (ones[k:] == 1).all()
    covs = np.array(covs)
    step_cov = np.abs(np.diff(covs)) / covs[:-1]
    jumps = np.array([np.abs(a - b)[(a.sum(-1) > 0) | (b.sum(-1) > 0)].mean() for a, b in zip(imgs[:-1], imgs[1:])])
    assert step_cov[k - 1] <= step_cov[k:].max(), (step_cov[k - 1], step_cov[k:])
    assert covs[k:].mean() / covs[:k].mean() == pytest.approx(1.0, abs=0.03)
    assert jumps[k - 1] <= np.delete(jumps, k - 1).max(), (jumps[k - 1], jumps)
