"""Orbit cameras and UsdGeomCamera prims."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError, SettingsError
from renderer.camera import make_camera, orbit_camera
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.synthetic import card_asset

BOX = np.array([[-1.0, 0.0, -1.0], [1.0, 4.0, 1.0]])


def _project(cam, p):
    q = cam.viewproj @ np.append(p, 1.0)
    return q[:3] / q[3]


def test_orbit_azimuth_convention():
    c = BOX.mean(0)
    e0 = orbit_camera(BOX, 0, 0).eye - c
    e90 = orbit_camera(BOX, 90, 0).eye - c
    top = orbit_camera(BOX, 0, 90).eye - c
    assert e0[2] > 0 and abs(e0[0]) < 1e-9 and abs(e0[1]) < 1e-9   # 0 = from +Z
    assert e90[0] > 0 and abs(e90[2]) < 1e-9                         # 90 = from +X
    assert top[1] > 0 and np.allclose(top[[0, 2]], 0, atol=1e-9)
    # the target is the box centre, at the image centre
    assert np.allclose(_project(orbit_camera(BOX, 37, 21), c)[:2], 0, atol=1e-9)


@pytest.mark.parametrize("fov", [20.0, 40.0, 75.0])
def test_bounding_sphere_fits_the_vertical_fov(fov):
    c, r = BOX.mean(0), 0.5 * np.linalg.norm(BOX[1] - BOX[0])
    cam = orbit_camera(BOX, 10, 30, 1.0, fov, aspect=1.5)
    d = np.linalg.norm(cam.eye - c)
    assert np.isclose(d, r / np.sin(np.radians(fov / 2)))
    # the sphere's silhouette touches the top edge of the image (DIST = 1)
    view_dir = (c - cam.eye) / d
    up = cam.view[1, :3]
    tangent = c + r * (np.cos(np.radians(fov / 2)) * up - np.sin(np.radians(fov / 2)) * view_dir)
    assert np.isclose(_project(cam, tangent)[1], 1.0, atol=1e-6)
    far = orbit_camera(BOX, 10, 30, 2.0, fov, 1.5)
    assert np.isclose(np.linalg.norm(far.eye - c), 2 * d)
    # everything of the box is inside the depth range
    corners = np.array([[BOX[i][0], BOX[j][1], BOX[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    assert all(-1 <= _project(cam, p)[2] <= 1 for p in corners)


def test_make_camera_parses_and_rejects():
    cam = make_camera("orbit:45,10", BOX, 1.0)
    assert cam.spec == "orbit:45,10,1.05"
    assert make_camera(None, BOX, 1.0, fov=30).fov_deg == 30
    for bad in ("orbit:1", "orbit:a,b", "sideways", "orbit:0,95"):
        with pytest.raises(SettingsError):
            make_camera(bad, BOX, 1.0)
    with pytest.raises(SettingsError):
        make_camera("/Cam", BOX, 1.0)  # a prim path needs a stage


def test_usd_camera_prim(tmp_path):
    from pxr import Gf, Usd, UsdGeom

    path = tmp_path / "cam.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1.5, 10))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100))
    stage.GetRootLayer().Save()
    c = make_camera("/Cam", BOX, 1.5, stage_path=path)
    assert np.allclose(c.eye, [0, 1.5, 10])
    assert np.isclose(c.fov_deg, np.degrees(2 * np.arctan(12 / 35)), atol=1e-4)
    # looks down its -Z: a point in front of it lands in the image centre
    assert np.allclose(_project(c, [0, 1.5, 0])[:2], 0, atol=1e-9)
    with pytest.raises(InputError):
        make_camera("/Nope", BOX, 1.0, stage_path=path)


def test_orbit_frames_the_plant_own_box_not_the_billboards():
    """The framing box is the original plant's mesh, whatever the bake's cards cover, so a view
    does not move when the billboards change; near/far still enclose everything drawn."""
    plant, tr, cloud, baked = card_asset([[0, 0, 0], [0, 0.5, 0]], [[0, 0, 1]] * 2, [[0, 1, 0]] * 2,
                                         (1.0, 1.0))
    box = plant.bounds()
    cams = []
    for grow in (1.0, 1.6):  # billboards as baked, then much larger (another epsilon)
        c = cloud.billboards[0]
        c.origin = c.origin - 0.5 * (grow - 1) * (c.size[0] * c.axis_u + c.size[1] * c.axis_v)
        c.size = c.size * grow
        sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
        assert np.allclose(sc.plant_bounds(), box)
        assert np.all(sc.bounds()[0] <= box[0] + 1e-9) and np.all(sc.bounds()[1] >= box[1] - 1e-9)
        cams.append(make_camera("orbit:30,20", sc.plant_bounds(), 1.0, None, None, sc.bounds()))
    assert np.allclose(cams[0].view, cams[1].view)
    assert np.allclose(cams[0].proj[:2], cams[1].proj[:2])
