"""Issue 11: every stage (load -> cleanup -> transfer -> cluster -> bake -> export -> render) on
every hard case of ``tests/hardcases.py``; all outputs finite in every stage, bad numbers refused
with one clear InputError. The failure each case guards against is written beside it in
``hardcases.CASES`` (and in docs/hard-cases.md).

The stages run once per case (cached per module); a test per stage then checks that stage's
invariants, so a failure names the stage. When a stage raised, its test fails with that error and
the later stages' tests fail saying which upstream stage broke (never skipped).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hardcases as H
from pipeline.errors import InputError
from pipeline.sh import sh_basis

STAGE_ORDER = ("raw", "plant", "transfer", "cloud", "baked", "usda")
STAGE_NAME = {"raw": "load", "plant": "cleanup", "transfer": "transfer", "cloud": "cluster",
              "baked": "bake", "usda": "export"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("hard_cases")


_RUNS: dict[str, tuple[H.StageOutputs, str | None, BaseException | None]] = {}


def staged(case: H.HardCase, folder) -> H.StageOutputs:
    """All stages of ``case`` (cached); remembers which stage raised."""
    if case.name not in _RUNS:
        out = H.StageOutputs(folder / "in" / case.name)
        failed, error = None, None
        try:
            out = _run(case, folder, out)
        except Exception as exc:  # noqa: BLE001 -- reported by the stage's own test
            error = exc
            failed = next((STAGE_NAME[s] for s in STAGE_ORDER if getattr(out, s) is None), "export")
        _RUNS[case.name] = (out, failed, error)
    out, failed, error = _RUNS[case.name]
    return out, failed, error


def _run(case, folder, out):
    return H.run_stages(case.write(folder / "in"), folder / "out", transfer=case.transfer,
                        out=out, name=case.name)


def stage_output(case, folder, stage: str):
    """The outputs up to ``stage``; raises the stage's own error, or fails naming the upstream
    stage that broke."""
    out, failed, error = staged(case, folder)
    if failed is not None:
        mine = STAGE_ORDER.index(stage)
        broke = [s for s in STAGE_ORDER if STAGE_NAME[s] == failed][0]
        if STAGE_ORDER.index(broke) == mine:
            raise error
        if STAGE_ORDER.index(broke) < mine:
            pytest.fail(f"upstream stage '{failed}' failed: {type(error).__name__}: {error}")
    return out


def ids(cases):
    return [c.name for c in cases]


def finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, np.float64))))


# ---------------------------------------------------------------------------------------------
# per stage, every case that must bake


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_load_outputs_finite(case, folder):
    out = stage_output(case, folder, "raw")
    p = out.raw
    assert p.n_faces > 0
    assert finite(p.positions) and finite(p.uvs)
    assert p.faces.min() >= 0 and p.faces.max() < p.n_vertices
    for m in p.materials:
        assert finite(m.base_color) and finite(m.reflectance) and finite(m.transmittance)


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_cleanup_keeps_area_and_outputs_finite(case, folder):
    out = stage_output(case, folder, "plant")
    raw, p = out.raw, out.plant
    assert p.n_faces > 0 and finite(p.positions) and finite(p.uvs)
    assert p.faces.min() >= 0 and p.faces.max() < p.n_vertices
    assert len(p.leaf_id) == len(p.double_sided) == p.n_faces
    rep = p.cleanup_report
    assert rep["area_check"]["ok"], rep["area_check"]
    # area only ever goes (never grows): removed = zero-area + duplicates + merged twins
    assert p.face_areas().sum() <= raw.face_areas().sum() * (1 + 1e-9)
    assert rep["topology_after"]["non_manifold_edges"] == 0


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_transfer_finite_and_bounded(case, folder):
    out = stage_output(case, folder, "transfer")
    tr, p = out.transfer, out.plant
    bands = case.transfer.get("bands", H.FAST_TRANSFER["bands"])
    v, s, k, c = tr.coeffs.shape
    assert (v, c) == (p.n_vertices, bands * bands) and tr.bands == bands
    assert finite(tr.coeffs)
    # Every point estimate obeys |T_c| <= (1 + max tau/rho) * max |Y_c| (visibility in [0, 1],
    # cosine-weighted estimator, translucency adds the other side scaled by tau/rho). The vertex
    # values are a least-squares fit to the vertex and card-interior points, which may overshoot
    # that a little (measured: 0.1 % at 32 samples; at 1 sample 9 %, and 31.5 % on the DC term
    # of one vertex after the oracle's ray rules changed which single ray each point casts):
    # 50 % still catches blow-ups, which are orders of magnitude.
    ymax = np.abs(sh_basis(_sphere_dirs(), bands)).max(0) * 1.0001
    ratio = max(float(np.max(m.transmittance / np.maximum(m.reflectance, 1e-4))) for m in p.materials)
    assert np.all(np.abs(tr.coeffs) <= 1.5 * (1 + ratio) * ymax + 1e-6)
    assert tr.coeffs[..., 0].min() >= -1e-6  # the DC term is an integral of visibility >= 0


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_cluster_assigns_every_face_once_within_the_bound(case, folder):
    out = stage_output(case, folder, "cloud")
    p, cloud = out.plant, out.cloud
    owned = np.concatenate([b.faces for b in cloud.billboards] + [cloud.bark_faces]).astype(np.int64)
    assert np.array_equal(np.sort(owned), np.arange(p.n_faces)), "a face is lost or carried twice"
    eps = cloud.epsilon * p.bounding_sphere_diameter()
    for i, b in enumerate(cloud.billboards):
        for f in ("normal", "origin", "axis_u", "axis_v", "size"):
            assert finite(getattr(b, f)), (i, f)
        assert np.all(b.size > 0) and abs(np.linalg.norm(b.normal) - 1) < 1e-9
        # independent check of the error bound: vertex distances to the plane
        d = np.abs(p.positions[p.faces[b.faces]].reshape(-1, 3) @ b.normal - b.offset).max()
        # the cluster measures in plant-centred coordinates; recomputed in world coordinates,
        # far from the origin, the float64 rounding of |x| (not of the diameter) is the slack
        slack = 1e-12 * p.bounding_sphere_diameter() + 64 * np.finfo(float).eps * (
            np.abs(p.positions).max() + abs(b.offset))
        assert d <= b.max_error * (1 + 1e-9) + slack
        if i not in cloud.stats["oversize"]:
            assert d <= eps * (1 + 1e-9), (i, d, eps)


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_bake_finite_at_every_level(case, folder):
    out = stage_output(case, folder, "baked")
    baked = out.baked
    assert len(baked.placements) == len(out.cloud.billboards)
    for atlas in baked.atlases:
        for lev in range(atlas.levels):
            col = atlas.color[lev]
            assert finite(col), lev
            assert col.min() >= 0 and col.max() <= 1, lev
            if atlas.color_back is not None:
                assert finite(atlas.color_back[lev])
        for side in atlas.sh:                        # SH chains start at level 1 (sh_scale 2)
            for lev, img in enumerate(side):
                assert finite(img), lev


@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_export_validates_and_reads_back_finite(case, folder):
    out = stage_output(case, folder, "usda")
    assert out.validation == [], out.validation
    a = out.asset
    assert a.plant.n_faces == out.plant.n_faces
    assert finite(a.plant.positions) and finite(a.transfer.coeffs)
    # the asset stores the transfer as half floats (usd_geom.transfer_primvars): within half a
    # unit in the last place of each value (2**-11 relative, 2**-25 absolute below 2**-14)
    c = out.transfer.coeffs
    np.testing.assert_array_equal(a.transfer.coeffs, c.astype(np.float16).astype(np.float32))
    assert np.all(np.abs(a.transfer.coeffs - c) <= np.maximum(np.abs(c) * 2.0 ** -11, 2.0 ** -25))
    for atlas in a.baked.atlases:
        assert all(finite(x) for x in atlas.color) and all(finite(x) for side in atlas.sh for x in side)


@pytest.mark.parametrize("lod", ["billboards", "original"])
@pytest.mark.parametrize("case", H.BAKE_CASES, ids=ids(H.BAKE_CASES))
def test_render_finite(case, lod, folder, renderer):
    out = stage_output(case, folder, "usda")
    from renderer.scene import load_scene

    lt = H.lighting_for(case, load_scene(out.usda))
    res = H.render_asset(renderer, out.usda, lt, lod)
    assert finite(res.linear) and res.linear.min() >= 0
    assert res.image.dtype == np.uint8
    if case.visible:
        assert res.linear[..., 3].mean() > 0.002, "the plant is not in the picture"


# ---------------------------------------------------------------------------------------------
# what individual cases must do beyond "finite"


def _get(name, folder, stage="usda"):
    return stage_output(H.BY_NAME[name], folder, stage)


def test_zero_area_faces_removed_slivers_kept(folder):
    out = _get("zero_area_and_slivers", folder, "plant")
    ops = out.plant.cleanup_report["operations"]["remove_zero_area_faces"]
    assert ops["faces_before"] - ops["faces_after"] == 2  # the collinear and the repeated-vertex face
    assert out.plant.n_faces == out.raw.n_faces - 2  # both slivers stay: they are real surface


def test_duplicated_and_coincident_faces_removed(folder):
    out = _get("duplicated_and_coincident_faces", folder, "plant")
    ref = H.base_plant(4, seed=2)
    assert out.plant.n_faces == len(ref.faces)
    assert out.plant.face_areas().sum() == pytest.approx(
        _spec_areas(ref).sum(), rel=1e-9)


def test_double_sided_pairs_merged_not_self_shadowed(folder):
    """Twins become one double-sided face, and the leaves are lit like the same plant with no
    twins at all (a card shadowed by its own reversed copy would come out black)."""
    out = _get("double_sided_leaf_pairs", folder, "transfer")
    ref_spec = H.base_plant(4, seed=3)
    twins = int(np.count_nonzero(ref_spec.face_material == 0))
    merged = out.plant.cleanup_report["operations"]["merge_double_sided_twins"]["pairs_merged"]
    assert merged == twins
    assert out.plant.n_faces == len(ref_spec.faces)
    ref = H.run_stages(H.write_obj(ref_spec, folder / "in" / "no_twins.obj"), folder / "out",
                       until="transfer")
    leaf_v = np.unique(out.plant.faces[out.plant.is_leaf_face()])
    a = out.transfer.coeffs[leaf_v, :, :, 0].mean()
    b = _matched(ref.plant, out.plant, ref.transfer.coeffs)[leaf_v, :, :, 0].mean()
    assert a == pytest.approx(b, rel=0.1)


def test_file_normals_never_change_the_light(folder):
    """Inverted (OBJ vn) and missing (GLB) normals: the transfer is the same as for the same
    mesh with correct normals -- the stages orient by the winding only."""
    for name, suffix in (("inverted_normals", ".obj"), ("missing_normals", ".glb")):
        out = _get(name, folder, "transfer")
        spec = H.BY_NAME[name].make()
        spec.normals = spec.vertex_normals()
        ref = H.run_stages(H.write_mesh(spec, folder / "in" / f"{name}_ref{suffix}"), folder / "out",
                           until="transfer")
        np.testing.assert_array_equal(ref.plant.faces, out.plant.faces)
        np.testing.assert_allclose(out.transfer.coeffs, ref.transfer.coeffs, rtol=0, atol=1e-6)


def test_missing_uvs_give_zero_uvs_and_agree_between_bake_and_render(folder, renderer):
    out = _get("missing_uvs", folder)
    assert np.all(out.raw.uvs == 0)
    lt = H.lighting_for(None)
    cov = [H.render_asset(renderer, out.usda, lt, lod).linear[..., 3].mean() for lod in ("billboards", "original")]
    assert cov[0] == pytest.approx(cov[1], abs=0.01)


def test_coplanar_plant_is_one_billboard(folder):
    out = _get("all_coplanar", folder, "cloud")
    assert len(out.cloud.billboards) == 1
    assert out.cloud.stats["max_error_m"] <= 1e-9 * out.plant.bounding_sphere_diameter()


def test_single_triangle_is_one_billboard(folder):
    out = _get("single_triangle", folder)
    assert out.plant.n_faces == 1 and len(out.cloud.billboards) == 1
    assert out.baked.stats.get("covered_texels", 1) > 0


def _leaf_alpha(out) -> float:
    """Mean level-0 alpha over the leaf billboards' rectangles."""
    leaf = out.plant.is_leaf_face()
    vals = []
    for b, pl in zip(out.cloud.billboards, out.baked.placements):
        if leaf[b.faces].all():
            a = out.baked.atlases[pl.atlas].color[0][pl.y:pl.y + pl.h, pl.x:pl.x + pl.w, 3]
            vals.append(a.mean())
    assert vals, "no leaf billboard"
    return float(np.mean(vals))


def test_transparent_leaves_vanish_everywhere(folder, renderer):
    """Fully transparent leaves: no leaf texel in the bake, no shadow on the bark in the
    transfer, and both LoDs show only the bark."""
    out = _get("transparent_leaf_texture", folder)
    opaque = _get("opaque_leaf_texture", folder)
    assert _leaf_alpha(out) == 0.0
    for atlas in out.baked.atlases:
        assert all(finite(img) for side in atlas.sh for img in side)
    lt = H.lighting_for(None)
    cov = [H.render_asset(renderer, out.usda, lt, lod).linear[..., 3].mean() for lod in ("billboards", "original")]
    cov_opaque = H.render_asset(renderer, opaque.usda, lt, "original").linear[..., 3].mean()
    assert cov[0] == pytest.approx(cov[1], abs=0.005)
    assert cov[1] < 0.5 * cov_opaque


def test_opaque_leaves_cover_their_cards(folder):
    out = _get("opaque_leaf_texture", folder)
    # every leaf billboard holds exactly one card here: its rectangle is the card
    assert _leaf_alpha(out) > 0.6


def test_alpha_exactly_at_cutoff_counts_as_opaque_everywhere(folder, renderer):
    """alpha == cutoff passes (glTF: opaque when alpha >= alphaCutoff) in the rays, the bake and
    the renderer alike: the case must give what the fully opaque leaves give."""
    at = _get("alpha_at_cutoff", folder)
    ref = dataclasses.replace(H.BY_NAME["opaque_leaf_texture"], name="opaque_leaf_texture_glb", suffix=".glb")
    op = stage_output(ref, folder, "usda")
    assert at.raw.materials[0].alpha_cutoff == pytest.approx(H.CUTOFF_AT, abs=0)
    np.testing.assert_array_equal(at.plant.faces, op.plant.faces)
    # rays: the same occlusion as opaque leaves
    np.testing.assert_allclose(at.transfer.coeffs, op.transfer.coeffs, rtol=0, atol=1e-4)
    # bake: full coverage like the opaque leaves
    assert _leaf_alpha(at) == pytest.approx(_leaf_alpha(op), abs=1e-6)
    lt = H.lighting_for(None)
    for lod in ("billboards", "original"):
        a = H.render_asset(renderer, at.usda, lt, lod).linear[..., 3].mean()
        b = H.render_asset(renderer, op.usda, lt, lod).linear[..., 3].mean()
        assert a == pytest.approx(b, abs=1e-3), lod


def test_sample_and_band_extremes_shapes(folder):
    assert _get("one_sample", folder, "transfer").transfer.samples == 1
    assert _get("one_band", folder, "transfer").transfer.coeffs.shape[3] == 1
    assert _get("eight_bands", folder, "transfer").transfer.coeffs.shape[3] == 64
    assert _get("eight_bands", folder).asset.baked.bands == 8


def _sunless(case):
    return dataclasses.replace(case, sun_irradiance=0.0)


def test_sun_below_horizon_adds_nothing(folder, renderer):
    case = H.BY_NAME["sun_below_horizon"]
    out = _get(case.name, folder)
    from renderer.scene import load_scene

    sc = load_scene(out.usda)
    for lod in ("billboards", "original"):
        below = H.render_asset(renderer, out.usda, H.lighting_for(case, sc), lod).linear
        none = H.render_asset(renderer, out.usda, H.lighting_for(_sunless(case), sc), lod).linear
        assert finite(below)
        np.testing.assert_allclose(below, none, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("name", ["sun_at_zenith", "sun_at_horizon", "edge_on_card"])
def test_sun_adds_light_and_never_removes_it(name, folder, renderer):
    """A sun above (or exactly at) the horizon only adds radiance: the frame with the sun is
    nowhere darker than the same frame without it (and brighter somewhere, except edge-on
    geometry lit exactly at grazing incidence)."""
    case = H.BY_NAME[name]
    out = _get(name, folder)
    from renderer.scene import load_scene

    sc = load_scene(out.usda)
    for lod in ("billboards", "original"):
        lit = H.render_asset(renderer, out.usda, H.lighting_for(case, sc), lod).linear
        dark = H.render_asset(renderer, out.usda, H.lighting_for(_sunless(case), sc), lod).linear
        assert finite(lit)
        np.testing.assert_array_equal(lit[..., 3], dark[..., 3])
        assert np.all(lit[..., :3] >= dark[..., :3] * (1 - 1e-4) - 1e-6), lod
        if name == "sun_at_zenith":
            assert lit[..., :3].sum() > 1.05 * dark[..., :3].sum(), lod


def test_zero_instances_in_a_forest_render(folder, renderer, tmp_path):
    """A forest with zero plant instances (and one with none at all) renders an empty ground."""
    from pipeline.export.forest import ForestSettings, make_forest
    from renderer.camera import make_camera
    from renderer.render import RenderSettings
    from renderer.scene import load_scene

    out = _get("opaque_leaf_texture", folder)
    for assets in ([out.usda], []):
        forest = make_forest(assets, tmp_path / f"forest{len(assets)}.usda",
                             ForestSettings(count=0, area=(4.0, 4.0)))
        sc = load_scene(forest)
        assert sc.n_instances == 0
        cam = make_camera(None, sc.plant_bounds(), 1.0, None, forest, sc.bounds())
        assert finite(cam.viewproj)
        res = renderer.render(sc, H.lighting_for(None, sc), cam,
                              RenderSettings(64, 64, msaa=0, shadow_size=256, background=False))
        assert finite(res.linear)


# ---------------------------------------------------------------------------------------------
# bad numbers: refused with one clear error, never propagated


@pytest.mark.parametrize("case", H.REJECT_CASES, ids=ids(H.REJECT_CASES))
def test_bad_numbers_refused_by_the_loader(case, tmp_path):
    path = case.write(tmp_path)
    from pipeline.load.dispatch import load_plant

    with pytest.raises(InputError) as err:
        load_plant(path)
    line = err.value.line()
    assert str(path) in line and "\n" not in line
    assert case.rejects in line.lower(), line


@pytest.mark.parametrize("case", H.REJECT_CASES, ids=ids(H.REJECT_CASES))
def test_bad_numbers_refused_by_the_job_leaving_nothing(case, tmp_path):
    from pipeline.job import bake_asset

    path = case.write(tmp_path / "in")
    with pytest.raises(InputError):
        bake_asset(path, tmp_path / "out", {"quality": "draft", "force": {"samples": 8},
                                            "bake": H.FAST_BAKE})
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def _nan_plant(where: str):
    from pipeline.model import Material, Plant

    spec = H.base_plant(3, seed=21)
    mats = [Material("leaf", texture=spec.materials[0].texture, alpha_mode="MASK", role="leaf",
                     double_sided=True, transmittance=np.array([0.04, 0.14, 0.02], np.float32),
                     reflectance=np.array([0.05, 0.13, 0.03], np.float32)),
            Material("bark")]
    p = Plant("nan_" + where, spec.positions.copy(), spec.faces.astype(np.int32), spec.uvs.copy(),
              spec.face_material.astype(np.int32), mats)
    if where == "positions":
        p.positions[1, 2] = np.nan
    else:
        p.uvs[0, 1, 1] = np.inf
    return p


@pytest.fixture(scope="module")
def good_small(tmp_path_factory):
    """The same plant as _nan_plant, fine, through the bake (artifacts for the later stages)."""
    d = tmp_path_factory.mktemp("good_small")
    return H.run_stages(H.write_obj(H.base_plant(3, seed=21), d / "good.obj"), d, until="bake")


@pytest.mark.parametrize("stage", ["cleanup", "transfer", "cluster", "bake", "export"])
@pytest.mark.parametrize("where", ["positions", "uvs"])
def test_every_stage_refuses_non_finite_input_it_is_handed(where, stage, good_small, tmp_path):
    """A Plant built in code (not loaded, so the loader's check never ran) with a NaN position /
    an Inf UV, handed to each stage entry point: InputError. For a stage that never reads the
    bad array (cluster ignores UVs) finite output is fine too -- but nothing non-finite may be
    passed on, and no other exception may escape."""
    from pipeline.bake.stage import BakeSettings, bake_textures
    from pipeline.cleanup.meshlab import cleanup_plant
    from pipeline.cluster.stage import cluster_plant
    from pipeline.export.usd_asset import export_asset
    from pipeline.transfer.stage import TransferSettings, compute_transfer

    good = good_small
    bad = _nan_plant(where)
    assert bad.n_vertices == good.plant.n_vertices and bad.n_faces == good.plant.n_faces
    bad.leaf_id = good.plant.leaf_id.copy()
    run, ok = {
        "cleanup": (lambda: cleanup_plant(bad), lambda r: finite(r.positions) and finite(r.uvs)),
        "transfer": (lambda: compute_transfer(bad, TransferSettings(samples=8, bands=2)),
                     lambda r: finite(r.coeffs)),
        "cluster": (lambda: cluster_plant(bad), lambda r: all(finite(b.origin) for b in r.billboards)),
        "bake": (lambda: bake_textures(bad, good.transfer, good.cloud, BakeSettings(**H.FAST_BAKE)),
                 lambda r: all(finite(a.color[0]) and finite(a.sh[0][0]) for a in r.atlases)),
        "export": (lambda: export_asset(bad, good.transfer, good.cloud, good.baked, good.plan, None,
                                        tmp_path / "asset"), lambda r: False),
    }[stage]
    try:
        res = run()
    except InputError as exc:
        assert "\n" not in exc.line()
        return
    assert where == "uvs" and stage == "cluster" and ok(res), f"{stage} accepted non-finite {where}"


# ---------------------------------------------------------------------------------------------
# helpers


def _sphere_dirs(n=4000):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    d = np.concatenate([d, np.eye(3), -np.eye(3)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _spec_areas(spec: H.MeshSpec) -> np.ndarray:
    p = spec.positions[spec.faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _matched(src_plant, dst_plant, values):
    """values per vertex of src_plant re-indexed onto dst_plant's vertices by position."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(src_plant.positions).query(dst_plant.positions)
    assert d.max() < 1e-9
    return values[idx]
