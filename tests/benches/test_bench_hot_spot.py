"""``plantbake bench hot-spot``: two cards one behind the other along the sun, the front one the
rear's whole shadow. Seen from the sun, every hit is lit; from the opposite side, none (the rear
card's back is all a camera there sees); the billboards' samples are half lit."""
from __future__ import annotations

import numpy as np

from bench.hot_spot import lit_fraction, seen_points
from bench.sun_spread import covered_samples
from pipeline.daylight import sun_direction
from pipeline.transfer.stage import TransferSettings, make_backend, prepare_scene
from renderer.synthetic import card_cloud, card_plant


def test_seen_from_the_sun_everything_is_lit_from_behind_nothing():
    s = sun_direction(time="09:30")
    up = np.cross(s, [0.0, 0.0, 1.0])
    up /= np.linalg.norm(up)
    plant = card_plant([[0, 0, 0], list(-1.0 * s)], [list(s), list(s)], [list(up), list(up)], (1.0, 1.0))
    scene = prepare_scene(plant, TransferSettings())
    backend = make_backend(scene, TransferSettings())
    fn = plant.face_normals().astype(np.float64)
    el = np.degrees(np.arcsin(s[1]))
    az = np.degrees(np.arctan2(s[0], s[2]))  # renderer.camera.orbit_direction's convention
    p, f = seen_points(plant, scene, backend, az, el, 64)
    assert len(f) > 100 and lit_fraction(scene, backend, fn, p, f, s).mean() > 0.99
    p, f = seen_points(plant, scene, backend, az + 180.0, -el, 64)
    assert len(f) > 100 and lit_fraction(scene, backend, fn, p, f, s).mean() < 0.01
    lit = np.concatenate([lit_fraction(scene, backend, fn, q, g, s)
                          for *_, q, g in covered_samples(plant, card_cloud(plant))])
    assert 0.45 < lit.mean() < 0.55
