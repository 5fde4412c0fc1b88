"""``plantbake bench render`` runs end to end on a tiny case and reports every mode, the pass
times, memory and the LoD levels it drew (the figures themselves are for docs/benchmarks.md)."""
from __future__ import annotations

from bench.render import MODES, run_bench


def test_bench_render_tiny():
    out = run_bench(counts=(30,), size=(64, 48), frames=1, compare_views=1, original_max=30, breakdown=True,
                    sweep=[0.0, 1e5])
    row = out["rows"][0]
    for lod in MODES:
        m = row[lod]
        assert m["frame_s"] > 0 and m["triangles"] > 0 and m["peak_rss_mb"] > 0 and m["gpu_buffer_mb"] > 0
        assert m["cpu_s"] > 0 and 0 < m["shadow_casters"] <= 30
        assert abs(m["frame_s"] - sum(m[k] for k in ("shadow_s", "sky_s", "main_s", "tonemap_s", "other_s"))) < 1e-6
    assert out["lod_levels"] == 4 and row["billboards"]["levels"][1] == row["billboards"]["instances_drawn"]
    assert sum(row["auto"]["levels"]) >= row["auto"]["instances_drawn"]  # band instances count twice
    assert row["auto_vs_billboards"] > 0 and row["auto_vs_original"] > 0
    assert len(out["load_avg"]) == 2
    cases = {c["case"]: c for c in out["breakdown"]["cases"]}
    levels = [c for name, c in cases.items() if name.startswith("level ")]
    assert len(levels) == 4 and cases["nothing (sky, tone map, LoD selection)"]["triangles"] == 0
    # the levels drawn alone add up to the whole frame (less the ground's two triangles)
    assert sum(c["triangles"] for c in levels) == cases["all levels + ground"]["triangles"] - 2
    assert cases["all + shadow pass"]["shadow_triangles"] > 0 and all(c["cpu_s_msaa4"] > 0 for c in levels)
    # the threshold sweep: 0 draws nothing at one sample, a huge one every drawn plant; each row
    # measured against the supersampled frame (a FLIP in [0, 1], nonzero: different samples)
    sw = {(c["msaa"], c["msaa_pixels"]): c for c in out["msaa_pixels_sweep"]["rows"]}
    assert sw[(4, 0.0)]["one_sample"] == 0 == sw[(0, 0.0)]["one_sample"]
    assert sw[(4, 1e5)]["one_sample"] == row["auto"]["instances_drawn"]
    assert all(0 < c["flip_vs_supersampled"] < 1 for c in sw.values())
