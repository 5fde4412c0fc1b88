"""Round trip: an exported asset reads back into artifacts equal to what was written."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pipeline.bake.texture_io")

from asset_artifacts import assert_same, make_all  # noqa: E402

from pipeline.errors import InputError  # noqa: E402
from pipeline.export.usd_asset import ExportSettings, export_asset  # noqa: E402
from pipeline.export.usd_read import AssetData, read_asset  # noqa: E402


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    arts = make_all()
    usda = export_asset(*arts, ExportSettings(), tmp_path_factory.mktemp("rt") / "a")
    return usda, arts


def half(a: np.ndarray) -> np.ndarray:
    """What a half-float primvar (usd_geom.transfer_primvars) gives back for ``a``."""
    return np.asarray(a, np.float16).astype(np.float32)


def as_half(cloud):
    """The cloud as read back: its bark mesh's transfer rounded to half floats."""
    bm = cloud.bark_mesh
    if bm is None or bm.coeffs is None:
        return cloud
    return dataclasses.replace(cloud, bark_mesh=dataclasses.replace(bm, coeffs=half(bm.coeffs)))


def test_round_trip_equals_what_was_written(written):
    usda, (plant, transfer, cloud, baked, plan) = written
    data = read_asset(usda)
    assert isinstance(data, AssetData) and data.name == "test_plant" and data.path == usda
    # the coefficients and their bounce part travel as half floats (usd_geom.transfer_primvars):
    # exactly the float16 rounding of what was written
    for got, want in ((data.transfer.coeffs, transfer.coeffs), (data.transfer.bounce, transfer.bounce)):
        assert np.array_equal(got, half(want))
    assert_same(dataclasses.replace(data.transfer, coeffs=None, bounce=None),
                dataclasses.replace(transfer, coeffs=None, bounce=None), "transfer")
    assert_same(data.cloud, as_half(cloud), "cloud")
    assert_same(data.plan, plan, "plan")
    assert data.manifest["name"] == "test_plant"
    # plant: all but the source path (set by the job) round-trip exactly
    assert_same(data.plant, plant, "plant")
    # atlases: whatever texture_io stores (half floats, 8-bit colour) within its precision
    assert_same(data.baked.placements, baked.placements, "placements")
    for f in ("texels_per_meter", "bands", "sides", "channels", "gutter", "stats"):
        assert_same(getattr(data.baked, f), getattr(baked, f), f)
    for a, b in zip(data.baked.atlases, baked.atlases):
        assert a.levels == b.levels and len(a.sh) == len(b.sh)
        for la, lb in zip(a.color, b.color):
            assert la.shape == lb.shape and np.allclose(la, lb, atol=1 / 255 + 1e-6)
        for sa, sb in zip(a.sh + a.sun + a.bounce, b.sh + b.sun + b.bounce):
            assert len(sa) == len(sb)
            for la, lb in zip(sa, sb):
                assert la.shape == lb.shape
                assert np.allclose(la, lb, atol=2e-3 * max(1.0, np.abs(lb).max()))


def test_round_trip_detects_a_change(written, tmp_path):
    """The comparison can fail: a different plant does not compare equal."""
    usda, (plant, *_rest) = written
    other = make_all(seed=3)[0]
    with pytest.raises(AssertionError):
        assert_same(read_asset(usda).plant, other, "plant")


def test_one_sided_single_channel(tmp_path):
    from asset_artifacts import make_baked, make_cloud, make_plan, make_plant, make_transfer

    plant = make_plant()
    transfer = make_transfer(plant, bands=2, sides=1, channels=1)
    cloud = make_cloud(plant, transfer)
    baked = make_baked(cloud, transfer)
    usda = export_asset(plant, transfer, cloud, baked, make_plan(), None, tmp_path / "x")
    data = read_asset(usda)
    assert data.transfer.coeffs.shape == (plant.n_vertices, 1, 1, 4)
    assert np.array_equal(data.transfer.coeffs, half(transfer.coeffs))
    assert np.array_equal(data.transfer.bounce, half(transfer.bounce))
    assert_same(data.cloud, as_half(cloud))


def test_not_an_asset(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_asset(tmp_path / "missing.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("not usd at all")
    with pytest.raises(InputError):
        read_asset(bad)
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "plain.usda"))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/x").GetPrim())
    stage.Save()
    with pytest.raises(InputError, match="not a plantbake asset"):
        read_asset(tmp_path / "plain.usda")
