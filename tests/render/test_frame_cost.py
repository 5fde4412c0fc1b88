"""What the frame skips to save time must not change it: shadow casters whose shadow cannot
reach the view (renderer.passes.shadow.shadow_reaches_view), the MSAA resolve (tone mapping
reads the samples), the sky behind the geometry (drawn last, depth-tested)."""
from __future__ import annotations

import numpy as np

from renderer.camera import Camera, look_at, perspective
from renderer.passes.shadow import shadow_reaches_view
from renderer.render import RenderSettings
from renderer.scene import Scene, ground_prototype, prototype_from_artifacts
from renderer.synthetic import bush, sun_lighting


def _camera(eye, target, fov=40.0, far=60.0):
    eye = np.asarray(eye, float)
    return Camera(look_at(eye, target), perspective(fov, 1.0, 0.1, far), eye, 0.1, far, fov, 1.0)


def test_shadow_reach_is_conservative_against_brute_force():
    rng = np.random.default_rng(3)
    cam = _camera([0, 2, 10], [0, 0, 0])
    planes = cam.frustum_planes()
    sun = np.array([-0.8, 0.35, 0.1])
    sun /= np.linalg.norm(sun)
    c = rng.uniform([-40, 0, -30], [40, 6, 15], (400, 3))
    r = rng.uniform(0.2, 1.5, 400)
    got = shadow_reaches_view(c, r, sun, 0.0, planes)
    # oracle: points of each swept sphere (centre line down to y = 0, and its radius around)
    t = np.linspace(0, 1, 200)
    reach = np.zeros(len(c), bool)
    for i in range(len(c)):
        line = c[i] - np.outer(t * (c[i][1] + r[i]) / sun[1], sun)
        d = line @ planes[:, :3].T + planes[:, 3]
        reach[i] = np.any(np.all(d >= -r[i], axis=1))
    assert np.all(got[reach])                   # never drops a caster whose shadow reaches the view
    assert reach.sum() > 20 and (~got).sum() > 50  # and it does drop some
    # a caster outside the view whose long evening shadow falls into it is kept
    outside = np.array([[30.0, 3.0, 0.0]])
    assert np.any(outside[0] @ planes[:, :3].T + planes[:, 3] < -0.5)  # outside the view
    assert not shadow_reaches_view(outside, np.array([0.5]), np.array([0.0, 1.0, 0.0]), 0.0, planes)[0]
    assert shadow_reaches_view(outside, np.array([0.5]), np.array([1.0, 0.1, 0.0]), 0.0, planes)[0]


def _forest():
    proto = prototype_from_artifacts(*bush(12, seed=4))
    xs = np.arange(-24, 25, 3.0)
    g = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    mats = np.tile(np.eye(4), (len(g), 1, 1))
    mats[:, 0, 3], mats[:, 2, 3] = g[:, 0], g[:, 1]
    q = np.array([[-30, 0, -30], [30, 0, -30], [30, 0, 30], [-30, 0, 30.0]])
    ground = ground_prototype(q, np.array([[0, 2, 1], [0, 3, 2]]), bands=proto.bands)
    return proto, mats, ground


def test_culled_shadow_casters_leave_the_image_unchanged(renderer):
    proto, mats, ground = _forest()
    cam = _camera([0, 2.5, 8], [-3, 0, 0], fov=35)
    lit = sun_lighting([0.9, 0.3, -0.1], sun=100.0, sky=0.3)  # low sun from +x: long shadows
    st = RenderSettings(128, 128, lod="billboards", msaa=4)
    culled = renderer.render(Scene([proto], [mats], ground), lit, cam, st)
    full = renderer.render(Scene([proto], [mats], ground), lit, cam, RenderSettings(128, 128, lod="billboards", msaa=4, cull=False))
    n = len(mats)
    assert 0 < culled.stats["shadow_casters"] < 0.6 * n and full.stats["shadow_casters"] == n
    assert np.array_equal(culled.image, full.image)
    # the casters kept include ones outside the view whose shadows are in it: without them the
    # image changes (so the rule above has something to get wrong)
    vis = np.all(np.einsum("nj,kj->nk", mats[:, :3, 3], cam.frustum_planes()[:, :3]) + cam.frustum_planes()[:, 3]
                 >= -proto.radius, axis=1)
    only_seen = renderer.render(Scene([proto], [mats[vis]], ground), lit, cam, st)
    assert culled.stats["shadow_casters"] > vis.sum()
    assert np.abs(only_seen.image.astype(int) - culled.image.astype(int)).max() > 20


def test_tonemap_reads_the_samples_as_their_mean(renderer):
    proto, mats, ground = _forest()
    cam = _camera([0, 2.5, 8], [-3, 0, 0], fov=35)
    lit = sun_lighting([0.3, 1.0, 0.2], sun=60.0, sky=0.5)
    with_lin = renderer.render(Scene([proto], [mats], ground), lit, cam, RenderSettings(96, 96, msaa=4, tonemap="clamp", exposure=0.5))
    no_lin = renderer.render(Scene([proto], [mats], ground), lit, cam, RenderSettings(96, 96, msaa=4, tonemap="clamp", exposure=0.5, read_linear=False))
    assert no_lin.linear is None and np.array_equal(with_lin.image, no_lin.image)
    # oracle: the clamp curve and sRGB encoding of the resolved (sample mean) linear image
    x = np.clip(with_lin.linear[..., :3] * 0.5, 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    edge = (with_lin.linear[..., 3] > 0) & (with_lin.linear[..., 3] < 1)
    assert edge.sum() > 30  # pixels whose samples differ: the mean is what is tested there
    assert np.abs(np.round(srgb * 255) - with_lin.image[..., :3]).max() <= 1
    assert np.abs(with_lin.linear[..., 3] * 255 - with_lin.image[..., 3]).max() <= 1
