"""``plantbake bench conditioning`` end to end on a small generated plant: a glTF rewrite is exact
(float32 in, float32 out), a 1e-3 rescale through the same format moves the transfer by no more
than its rounding, the JSON carries every cell, and the ray-flip count adds up."""
from __future__ import annotations

import json

from click.testing import CliRunner

from bench.conditioning import cmd


def test_bench_conditioning_smoke(tmp_path):
    out = tmp_path / "cond.json"
    res = CliRunner().invoke(cmd, ["--plants", "generated:broadleaf:800", "--moves", "unchanged,scale 1e-3",
                                   "--formats", "glb", "--samples", "16", "--flips", "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    entry = next(iter(json.loads(out.read_text())["plants"].values()))
    assert entry["billboards"] > 0 and entry["seed_noise"] > 0
    same = entry["moves"]["unchanged"]["glb"]
    assert same["relative_rms"] == 0.0 and same["billboards"] == entry["billboards"]
    scaled = entry["moves"]["scale 1e-3"]["glb"]
    assert scaled["relative_rms_vs_rewrite"] is not None and scaled["relative_rms_vs_rewrite"] < entry["seed_noise"]
    flips = entry["ray_flips"]
    assert flips["rays"] > 0 and 0 <= flips["flips"] < 0.05 * flips["rays"]
    assert sum(flips["causes"].values()) == flips["flips"]
