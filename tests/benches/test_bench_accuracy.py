"""``plantbake bench accuracy``: the sweep on a tiny generated plant, its report, its metrics."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from bench.accuracy import cmd, pareto_front, relative_rms, sweep, Setting, translucent_card
from bench.accuracy.settings import SWEEP_QUICK
from pipeline.plan.effects import QUALITY_PRESETS


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    from pipeline.examples.generate import write_example

    root = tmp_path_factory.mktemp("accuracy")
    plant = write_example("broadleaf", root / "plant" / "tiny.obj", size=700)
    out = root / "report"
    args = [str(plant), "-o", str(out), "--quick", "--knobs", "samples,bands,two_sided,sun_table",
            "--reference-samples", "2048", "--size", "96", "--views", "2", "--base", "bounces=3"]
    res = CliRunner().invoke(cmd, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out, json.loads((out / "report.json").read_text()), res.output, args


def _rows(report, knob):
    return [r for r in report["sweep"] if r["knob"] == knob]


def test_quick_writes_report_plots_and_reference(quick_report):
    out, report, output, _ = quick_report
    assert (out / "report.md").is_file() and "| knob | value |" in (out / "report.md").read_text()
    for name in ("accuracy_overview.png", "accuracy_samples.png", "accuracy_bands.png", "translucent_card.png"):
        assert (out / name).stat().st_size > 1000, name
        assert name in report["plots"]
    assert list((out / "reference").glob("reference-*.npz")), "reference not cached"
    assert len(list((out / "reference" / "pathtraced").glob("*.npy"))) == 12, "path-traced references not cached"
    assert not list((out / "assets").glob("*")), "temporary exports left behind"
    assert "transfer err" in output  # the table on stdout
    for r in report["sweep"]:
        assert r["seconds_total"] > 0 and r["asset_bytes"] > 0 and r["peak_rss_mb"] > 0
        assert 0 <= r["flip"] <= 1 and np.isfinite(r["psnr_db"])
        assert 0 < r["flip_pathtraced"] <= 1 and 0 < r["flip_floor_pathtraced"] < 1
        assert 0 < r["coverage_ratio_pathtraced"] < 2 and len(r["image_pathtraced_per_view"]) == 6
        assert set(r["stages"]) == {"transfer", "cluster", "bake", "export"}


def test_transfer_error_falls_with_samples(quick_report):
    _, report, _, _ = quick_report
    rows = sorted(_rows(report, "samples"), key=lambda r: r["value"])
    errs = [r["transfer_rel_rms"] for r in rows]
    # the quick values and the baseline's own (the default preset's, per covered point)
    assert [r["value"] for r in rows] == sorted({*SWEEP_QUICK["samples"], QUALITY_PRESETS["default"].samples})
    assert errs[0] > errs[1] > errs[2] > errs[3], errs
    # baseline bounces = the reference's (3): only Monte Carlo error is left, and 16x the rays
    # should cut it at least 2x (1/sqrt(N) would be 4x)
    assert errs[0] > 2 * errs[3], errs


def test_work_is_reused_and_bands_cost_size(quick_report):
    _, report, _, _ = quick_report
    # one cloud for every setting here (epsilon is not swept): clustered once, reused after
    reused = [r["stages"]["cluster"]["reused"] for r in report["sweep"]]
    assert reused.count(False) == 1
    bands = sorted(_rows(report, "bands"), key=lambda r: r["value"])
    assert [r["coefficients"] for r in bands] == [4, 9, 16]
    assert bands[0]["asset_bytes"] < bands[-1]["asset_bytes"]
    # truncating bands shows in the full-sphere error: more bands, less error
    full = [r["transfer_rel_rms_all_bands"] for r in bands]
    assert full[0] > full[1] > full[2], full
    one = [r for r in _rows(report, "two_sided") if r["value"] is False][0]
    two = [r for r in _rows(report, "two_sided") if r["value"] is True][0]
    assert one["transfer_shape"][1] == 1 and two["transfer_shape"][1] == 2
    assert one["transfer_rel_rms"] > 2 * two["transfer_rel_rms"]  # the back side is missing


def test_the_sun_table_knob_bakes_it_or_not(quick_report):
    """``never`` leaves the table out; ``auto`` (the baseline) bakes it exactly where the relief
    is left out, and the table's textures cost asset bytes."""
    _, report, _, _ = quick_report
    rows = {r["value"]: r for r in _rows(report, "sun_table")}
    assert set(rows) == {"never", "auto"}
    assert not rows["never"]["sun_table_baked"]
    assert rows["auto"]["sun_table_baked"] is (not rows["auto"]["relief_kept"])
    assert rows["auto"]["setting"]["sun_table"] == "auto" == report["baseline"]["sun_table"]
    if rows["auto"]["sun_table_baked"]:
        assert rows["auto"]["asset_bytes"] > rows["never"]["asset_bytes"]
    else:
        assert rows["auto"]["asset_bytes"] == rows["never"]["asset_bytes"]


def test_translucent_card_two_bands_do_not_follow_the_light():
    card = translucent_card(bands_list=(2, 3), ref_bands=6, samples=512, angles=37)
    rows = {r["bands"]: r for r in card["rows"]}
    # green transmits about as much as it reflects: 2 bands lose almost all directional response
    assert rows[2]["directional_swing_green"] < 0.25
    assert rows[3]["directional_swing_green"] > 0.6
    assert rows[2]["rel_rms_vs_exact"] > 1.5 * rows[3]["rel_rms_vs_exact"]
    assert abs(rows[3]["front_grazing_green"]) < 0.5 * rows[3]["front_normal_green"]


def test_pareto_front_and_sweep_shape():
    pts = [(1.0, 0.5), (2.0, 0.4), (3.0, 0.45), (0.5, 0.9), (4.0, 0.1)]
    assert pareto_front(pts) == [3, 0, 1, 4]
    base = Setting(1024, 3, 1, True, 0.02, 1 << 16, False)
    entries = sweep(base, "quick", ["samples", "bounces"], {})
    assert [e[1] for e in entries if e[0] == "samples"] == [64, 256, 1024]
    assert all(e[2].bands == 3 for e in entries)  # the others stay at the baseline
    # a texel count replaces the preset's floor (as --texels does); the baseline's count keeps it
    tex = sweep(base, "quick", ["texels"], {})
    assert base.floor and all((e[2].floor is None) == (e[1] != base.texels) for e in tex)
    ref = np.ones((4, 2, 3, 9))
    assert relative_rms(ref, ref) == 0.0
    # a 1-band transfer against 3 bands: kept-band error 0, full error counts the missing 8
    one = np.ones((4, 2, 3, 1))
    assert relative_rms(one, ref) == 0.0
    assert relative_rms(one, ref, kept_bands=False) == pytest.approx(np.sqrt(8 / 9))


def test_bad_input_is_one_line_exit_2(tmp_path):
    from pipeline.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["bench", "accuracy", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "r")])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["bench", "accuracy", str(tmp_path / "missing.obj"), "-o", str(tmp_path / "r"), "--knobs", "nope"])
    assert e.value.code == 2


def test_rerun_uses_cached_reference(quick_report):
    """Last: it rewrites the fixture's report (samples only, no plots)."""
    out, _, _, args = quick_report
    rerun = [args[0], "-o", str(out), "--quick", "--knobs", "samples", *args[6:], "--no-plots"]
    res = CliRunner().invoke(cmd, rerun, catch_exceptions=False)
    assert res.exit_code == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["reference"]["cached"] is True
    assert {r["knob"] for r in rep["sweep"]} == {"samples"}


def test_settings_are_ranked_by_the_path_traced_error_where_it_was_measured():
    from bench.accuracy.pareto import image_error, image_error_name

    self_only = {"flip": 0.2}
    both = {"flip": 0.2, "flip_pathtraced": 0.4}
    assert image_error(self_only) == 0.2 and image_error(both) == 0.4
    assert "path-traced" in image_error_name([both, both])
    assert "original LoD" in image_error_name([both, self_only])
    # the self-reference alone would put the cheaper setting on the front; the path tracer does not
    rows = [{"flip": 0.30, "flip_pathtraced": 0.50}, {"flip": 0.35, "flip_pathtraced": 0.40}]
    pts = [(1.0, image_error(rows[0])), (2.0, image_error(rows[1]))]
    assert pareto_front(pts) == [0, 1]
    pts_self = [(1.0, 0.30), (2.0, 0.35)]
    assert pareto_front(pts_self) == [0]


def test_presets_are_measured_at_their_own_error_bound():
    # the presets' rows bake each preset whole: its epsilon too, not the baseline's
    from bench.accuracy.settings import preset_settings
    from pipeline.plan.effects import QUALITY_PRESETS
    from renderer.synthetic import bush

    plant = bush(8, seed=3)[0]
    base = Setting(1024, 3, 1, True, 0.02, 1 << 15, False)
    got = preset_settings(plant, base)
    assert set(got) == set(QUALITY_PRESETS)
    for name, s in got.items():
        assert s.epsilon == QUALITY_PRESETS[name]["epsilon"] and s.texels == base.texels
        assert s.samples == QUALITY_PRESETS[name]["samples"] and s.per_texel == QUALITY_PRESETS[name]["per_texel"]
        assert s.floor == QUALITY_PRESETS[name]["min_texels_per_diameter"]
        assert s.sh_scale == QUALITY_PRESETS[name]["sh_scale"]
        assert s.sun_table_scale == QUALITY_PRESETS[name]["sun_table_scale"]
    assert len({s.epsilon for s in got.values()}) == 3
