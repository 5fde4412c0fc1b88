"""``--material TARGET:key=value``: leaf/bark overrides at bake time (through JobSettings into the
load stage) and at render time (renderer.material_override: the translucency remix)."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.cli.options import merge_material_overrides, parse_material_specs
from pipeline.errors import SettingsError
from renderer.material_override import apply_material_overrides, material_ratio, remix_ratio

pytest.importorskip("pipeline.cleanup.meshlab")

# no bounces: the render-time remix holds only for transfer without interreflection
FAST = ["--quality", "draft", "--samples", "32", "--bands", "3", "--bounces", "0"]


def run(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


# ---------------------------------------------------------------------------------------------
# the spec parser


def test_parse_specs_numbers_triples_and_merging():
    d = parse_material_specs(["leaf:reflectance=0.1,transmittance=0.05/0.12/0.02",
                              "bark:albedo=0.3", "leaf:reflectance=0.2", "Needles:transmittance=0"])
    assert d == {"leaf": {"reflectance": 0.2, "transmittance": [0.05, 0.12, 0.02]},
                 "bark": {"albedo": 0.3}, "Needles": {"transmittance": 0.0}}
    assert merge_material_overrides({"leaf": {"reflectance": 0.1, "transmittance": 0.1}},
                                    {"leaf": {"transmittance": 0.0}}) == \
        {"leaf": {"reflectance": 0.1, "transmittance": 0.0}}


@pytest.mark.parametrize("spec", ["leaf", "leaf:", ":reflectance=0.1", "leaf:reflectance",
                                  "leaf:albedo=0.2", "bark:transmittance=0.1", "leaf:reflectance=1.5",
                                  "leaf:reflectance=0.1/0.2", "leaf:reflectance=nan", "leaf:reflectance=x",
                                  "leaf:reflectance=-0.1"])
def test_parse_specs_rejects(spec):
    with pytest.raises(SettingsError):
        parse_material_specs([spec])


# ---------------------------------------------------------------------------------------------
# the remix itself


def test_remix_with_same_ratio_is_identity():
    rng = np.random.default_rng(1)
    f, b = rng.normal(size=(2, 50, 3, 9)).astype(np.float32)
    r = rng.uniform(0.0, 0.9, size=(50, 3))
    nf, nb = remix_ratio(f, b, r, r)
    assert np.array_equal(nf, f) and np.array_equal(nb, b)


@pytest.mark.parametrize("r_old", [(0.8, 1.077, 0.667), (0.0, 0.0, 0.0), (2.0, 0.3, 1.3)])
def test_remix_of_synthetic_transfer_equals_new_ratio(r_old):
    rng = np.random.default_rng(2)
    a, b = rng.uniform(-0.5, 0.5, size=(2, 200, 3, 9))
    r = np.asarray(r_old)[None, :, None]
    tf, tb = a + r * b, b + r * a
    for r_new in [(0.0, 0.0, 0.0), (0.3, 0.9, 0.1), (1.5, 0.2, 0.6)]:
        rn = np.asarray(r_new)[None, :, None]
        nf, nb = remix_ratio(tf, tb, np.asarray(r_old), np.asarray(r_new))
        np.testing.assert_allclose(nf, a + rn * b, atol=1e-5)
        np.testing.assert_allclose(nb, b + rn * a, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# bake and render of a tiny generated plant


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from pipeline.examples.generate import write_example

    folder = tmp_path_factory.mktemp("mat")
    settings = folder / "settings.json"
    settings.write_text(json.dumps({"bake": {"target_texels": 65536, "mip_levels": 3}}))
    obj = write_example("broadleaf", folder / "in" / "bush.obj", seed=1, size=800)
    out = {}
    for key, extra in (("default", []), ("opaque", ["--material", "leaf:transmittance=0"])):
        r = run("bake", obj, "-o", folder / key, *FAST, "--settings", settings, "-q", *extra)
        assert r.returncode == 0, r.stderr
        out[key] = folder / key / "bush" / "bush.usda"
    return out


def test_bake_material_override_reaches_manifest_plan_and_transfer(baked):
    from pipeline.export.usd_read import read_asset

    d, o = read_asset(baked["default"]), read_asset(baked["opaque"])
    assert o.manifest["settings"]["load"]["material_overrides"] == {"leaf": {"transmittance": 0.0}}
    assert d.plan.translucency and not o.plan.translucency
    leaf = [m for m in o.plant.materials if m.role == "leaf"][0]
    assert np.all(leaf.transmittance == 0)
    dc, oc = d.transfer.coeffs, o.transfer.coeffs
    assert dc.shape[1] == oc.shape[1] == 2
    back_d = dc[:, 1].mean(axis=1)  # channels averaged
    assert np.abs(back_d - oc[:, 1, 0]).max() > 1e-2


def test_render_time_remix_matches_a_rebake_on_the_original(baked):
    """Same sample sets in both bakes, so A and B agree: the remixed default asset equals the
    asset baked with the override (per-vertex transfer), up to the rounding of the half floats
    both assets store their transfer in (usd_geom.transfer_primvars: 2**-11 of each value, and the
    remix combines several of them)."""
    from pipeline.export.usd_read import read_asset

    d, o = read_asset(baked["default"]), read_asset(baked["opaque"])
    plant, transfer, cloud, bk, info = apply_material_overrides(
        d.plant, d.transfer, d.cloud, d.baked, {"leaf": {"transmittance": 0}})
    assert transfer.coeffs.shape[2] == bk.channels == 3
    # each stored value is within 2**-11 of itself; the remix f' = (f - r b) / (1 - r^2) amplifies
    # that by at most (1 + r) / |1 - r^2| = 1 / |1 - r|, r the leaf's tau / rho (1.08 here: 13x)
    leaf = [m for m in d.plant.materials if m.role == "leaf"][0]
    r = material_ratio(leaf, True)
    assert np.all(r > 0) and np.all(np.abs(1 - r) > 0.05)
    want = np.broadcast_to(o.transfer.coeffs, transfer.coeffs.shape)
    amp = float(np.max(1.0 / np.abs(1.0 - r)))
    bound = 2.0 ** -11 * (np.abs(d.transfer.coeffs).max() * amp + np.abs(want).max()) + 1e-6
    assert np.abs(transfer.coeffs - want).max() <= bound
    assert np.abs(transfer.coeffs - want).mean() <= 0.1 * bound  # the bound is a worst case
    kc = bk.channels * transfer.bands ** 2
    assert all(lv.shape[2] == kc for a in bk.atlases for side in a.sh for lv in side)
    assert not np.shares_memory(transfer.coeffs, d.transfer.coeffs)  # inputs untouched


def test_k1_to_k3_and_base_colour_scaling(baked):
    from pipeline.export.usd_read import read_asset
    from renderer.scene import prototype_from_artifacts

    o = read_asset(baked["opaque"])
    assert o.transfer.channels == 1
    new = {"leaf": {"transmittance": [0.05, 0.12, 0.02], "reflectance": 0.1}, "bark": {"albedo": 0.4}}
    plant, transfer, cloud, bk, _ = apply_material_overrides(o.plant, o.transfer, o.cloud, o.baked, new)
    assert transfer.channels == 3 and bk.channels == 3
    # from r = 0 the remix is exact: front' = front + r' back
    leaf_v = np.unique(o.plant.faces[np.isin(o.plant.face_material,
                                             [i for i, m in enumerate(o.plant.materials) if m.role == "leaf"])])
    bark_v = np.setdiff1d(np.arange(o.plant.n_vertices), leaf_v)
    r = np.array([0.5, 1.2, 0.2])
    f0, b0 = o.transfer.coeffs[:, 0, 0], o.transfer.coeffs[:, 1, 0]
    only_leaf = np.setdiff1d(leaf_v, np.unique(o.plant.faces[np.isin(
        o.plant.face_material, [i for i, m in enumerate(o.plant.materials) if m.role == "bark"])]))
    np.testing.assert_allclose(transfer.coeffs[only_leaf, 0],
                               f0[only_leaf, None] + r[None, :, None] * b0[only_leaf, None], atol=1e-5)
    np.testing.assert_array_equal(transfer.coeffs[bark_v, 0], np.repeat(f0[bark_v, None], 3, 1))
    for m_old, m_new in zip(o.plant.materials, plant.materials):
        scale = np.asarray(m_new.reflectance) / np.asarray(m_old.reflectance)
        np.testing.assert_allclose(m_new.base_color[:3], m_old.base_color[:3] * scale, rtol=1e-5)
        assert not np.allclose(scale, 1.0)
    proto = prototype_from_artifacts(plant, transfer, cloud, bk)
    assert proto.channels == 3


def test_refusals(baked):
    from pipeline.export.usd_read import read_asset

    d = read_asset(baked["default"])
    args = (d.plant, d.transfer, d.cloud, d.baked)
    one_sided = dataclasses.replace(d.transfer, coeffs=d.transfer.coeffs[:, :1])
    with pytest.raises(SettingsError, match="one-sided"):
        apply_material_overrides(d.plant, one_sided, d.cloud, d.baked, {"leaf": {"transmittance": 0}})
    bounced = dataclasses.replace(d.transfer, effects=[*d.transfer.effects, "interreflection"])
    with pytest.raises(SettingsError, match="re-bake with --material"):
        apply_material_overrides(d.plant, bounced, d.cloud, d.baked, {"leaf": {"transmittance": 0}})
    # reflectance == transmittance in the bake: r = 1, front == back, nothing to remix from
    mats = [dataclasses.replace(m, transmittance=np.array(m.reflectance)) if m.role == "leaf" else m
            for m in d.plant.materials]
    with pytest.raises(SettingsError, match="ill-conditioned.*re-bake with --material"):
        apply_material_overrides(dataclasses.replace(d.plant, materials=mats), *args[1:],
                                 {"leaf": {"transmittance": 0}})
    with pytest.raises(SettingsError, match="no material"):
        apply_material_overrides(*args, {"no_such_material": {"albedo": 0.2}})
    # nothing to remix: no refusal even with bounces
    apply_material_overrides(d.plant, bounced, d.cloud, d.baked, {"bark": {"albedo": list(
        map(float, [m for m in d.plant.materials if m.role == "bark"][0].reflectance))}})


def test_render_cli_material_changes_the_image(baked, tmp_path):
    from PIL import Image

    imgs = {}
    for key, extra in (("a", []), ("b", ["--material", "leaf:transmittance=0"])):
        r = run("render", baked["default"], "-o", tmp_path / f"{key}.png", "--size", "96x96",
                "--time", "08:00", "--no-background", "-q", *extra)
        assert r.returncode == 0, r.stderr
        imgs[key] = np.asarray(Image.open(tmp_path / f"{key}.png"), np.float64)
    plant = (imgs["a"][..., 3] > 128) & (imgs["b"][..., 3] > 128)
    assert plant.mean() > 0.02
    diff = np.abs(imgs["a"][..., :3] - imgs["b"][..., :3])[plant].mean()
    assert diff > 2.0, diff


@pytest.mark.parametrize("cmd", ["render", "bake"])
def test_bad_spec_exits_2_with_one_line(baked, tmp_path, cmd):
    target = baked["default"] if cmd == "render" else baked["default"].with_suffix(".obj")
    r = run(cmd, target, "-o", tmp_path / "x.png", "--material", "leaf:albedo=7", "-q")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("plantbake: error:") and "--material" in lines[0]
    assert not (tmp_path / "x.png").exists()
