"""`plantbake bench sun-cost`: both sun modes timed in one run on a small forest."""
from __future__ import annotations

import json

from click.testing import CliRunner

from bench.cli import bench_group as bench


def test_bench_sun_cost_times_both_modes(tmp_path):
    out = tmp_path / "s.json"
    res = CliRunner().invoke(bench, ["sun-cost", "--count", "20", "--size", "96x64", "--repeats", "1",
                                     "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    assert d["sun_split"]  # the synthetic bush carries sun data, so 'direct' is really measured
    assert set(d["modes"]) == {"transfer", "direct"} and d["cpu_ratio"]["transfer"] == 1.0
    assert all(v["cpu_s"] > 0 and len(v["cpu_s_frames"]) == 1 for v in d["modes"].values())
