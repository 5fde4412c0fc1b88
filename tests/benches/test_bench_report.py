"""``plantbake bench report`` end to end on a tiny library: real bakes, replicas, a cold and a
warm build, page loads in headless Chromium."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from bench.report import cmd


@pytest.mark.slow
def test_bench_report_smoke(tmp_path):
    out = tmp_path / "bench.json"
    res = CliRunner().invoke(cmd, ["--assets", "4", "--size", "32", "--loads", "1",
                                   "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    row = json.loads(out.read_text())["rows"][0]
    assert row["assets"] == 4 and row["failed"] == 0 and row["cards"] == 4
    assert row["cold_thumbnails"]["rendered"] == 4 and row["warm_thumbnails"]["cached"] == 4
    assert row["console_errors"] == 0 and 0 < row["ready_ms"] <= row["load_ms"]
    assert row["warm_s"] < row["cold_s"]
