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


def test_billboards_of_flat_cards_show_what_the_plant_shows():
    """Cards on their own billboards flatten onto themselves: the flattened plant is the plant,
    everything the billboards show the original shows too, and from the sun every measure of
    what they show is lit, from behind none."""
    from bench.hot_spot import billboards_seen, flattened

    s = sun_direction(time="09:30")
    up = np.cross(s, [0.0, 0.0, 1.0])
    up /= np.linalg.norm(up)
    plant = card_plant([[0, 0, 0], list(-1.0 * s)], [list(s), list(s)], [list(up), list(up)], (1.0, 1.0))
    cloud = card_cloud(plant)
    flat, owner = flattened(plant, cloud)
    assert np.allclose(flat.positions[flat.faces], plant.positions[plant.faces], atol=1e-12)
    assert (owner >= 0).all()
    scene = prepare_scene(plant, TransferSettings())
    backend = make_backend(scene, TransferSettings())
    import bench.hot_spot as hs
    el = np.degrees(np.arcsin(s[1]))
    az = np.degrees(np.arctan2(s[0], s[2]))
    old = hs.AZIMUTHS, hs.ELEVATIONS
    try:  # the sun's own direction and the opposite one as the grid
        hs.AZIMUTHS, hs.ELEVATIONS = (az, az + 180.0), (el, -el)
        rows = {(r["azimuth"], r["elevation"]): r for r in billboards_seen(plant, cloud, scene, backend, s, 48)}
    finally:
        hs.AZIMUTHS, hs.ELEVATIONS = old
    front, back = rows[(az, el)], rows[(az + 180.0, -el)]
    for row, want in ((front, 1.0), (back, 0.0)):
        assert row["hits"] > 100 and row["hits_in_a_block"] > 0.99
        assert row["shown_in_original"] > 0.99
        for key in ("table", "seen_table", "cloud_shadow"):
            assert abs(row[key] - want) < 0.01, (key, row)
