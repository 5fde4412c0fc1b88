"""``plantbake bench sun-spread``: the folded normal's E|c| against sampled normal distributions,
and the bench on a sheet whose strips straddle the sun (the mean normal's rule short, the spread
close), through the command line."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from bench.cli import bench_group as bench
from bench.sun_spread import mean_abs_cos, measure

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))


def test_mean_abs_cos_is_the_folded_normal():
    rng = np.random.default_rng(0)
    for mu, sd in ((0.0, 0.3), (0.4, 0.2), (-0.7, 0.5), (0.2, 1e-6)):
        x = rng.normal(mu, sd, 400_000)
        assert abs(mean_abs_cos(np.array(mu), np.array(sd * sd)) - np.abs(x).mean()) < 2e-3, (mu, sd)
    assert mean_abs_cos(np.array(-0.3), np.array(0.0)) == 0.3  # one leaf: |mu|


def test_the_spread_lights_strips_either_side_of_the_terminator(tmp_path):
    from test_direct_sun import corrugated_sheet

    plant, cloud = corrugated_sheet(64, tilt_deg=60.0)
    s = np.array([[np.sin(np.radians(45.0)), np.cos(np.radians(45.0)), 0.0]])
    from pipeline.bake.stage import BakeSettings

    res = measure(plant, cloud, s, blocks=(1, 4), settings=BakeSettings(texels_per_meter=32))  # 2 strips a texel
    for b in (1, 4):
        # both sides: from above 0.732 (mean normal) / 0.954 (spread), from below, where the
        # lit strips are the ones turned away from above, 0 / 0.83 of their light
        assert res[b]["mean_normal"][0] < 0.6           # 0.577
        assert 0.9 < res[b]["spread"][0] < 1.0          # 0.927: the two-valued worst case
    # the command on a generated conifer: the spread within 1 % of the samples' mean at every block
    from pipeline.examples.generate import write_example

    path = write_example("conifer", tmp_path / "conifer.obj", size=800)
    out = tmp_path / "spread.json"
    r = CliRunner().invoke(bench, ["sun-spread", str(path), "--json-out", str(out)], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert "| conifer.obj | spread |" in r.output
    got = json.loads(out.read_text())["plants"][str(path)]
    for b, v in got.items():
        assert all(abs(x - 1.0) < 0.01 for x in v["spread"]), (b, v)
        assert min(v["mean_normal"]) <= min(v["spread"]) + 1e-6
