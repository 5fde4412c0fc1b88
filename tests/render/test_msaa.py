"""``--msaa`` reaches the frame (render, compare and view share it): the samples used are in
``render --json``'s stats, and a one-sample frame keeps the plant's coverage."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hostile import run_cli
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("msaa")
    return export_asset(*bush(16, seed=10), EffectPlan(), ExportSettings(name="b"), root / "b")


def test_render_msaa_flag(asset, tmp_path):
    from PIL import Image

    cover = {}
    for m in ("0", "4", None):
        out = tmp_path / f"m{m}.png"
        r = run_cli(["render", asset, "-o", out, "--size", "160x120", "--no-background", "--json", "-q",
                     *(["--msaa", m] if m else [])], tmp_path)
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["stats"]["msaa"] == int(m or 4)  # 4 is the default
        cover[m] = float(np.asarray(Image.open(out), np.float64)[..., 3].sum())
    assert cover["4"] == cover[None]
    assert cover["4"] > 0 and abs(cover["0"] / cover["4"] - 1.0) < 0.03, cover
    r = run_cli(["render", asset, "-o", tmp_path / "x.png", "--msaa", "3"], tmp_path)
    assert r.returncode == 2 and "--msaa" in r.stderr


def test_render_msaa_pixels_flag(asset, tmp_path):
    """``--msaa-pixels`` reaches the frame: a plant drawn 160 px across goes to the one-sample
    pass only when the flag is above that; a negative value is one error line, exit 2."""
    counts = {}
    for px in ("0", "40", "100000"):
        r = run_cli(["render", asset, "-o", tmp_path / f"p{px}.png", "--size", "160x120", "--json", "-q",
                     "--msaa-pixels", px], tmp_path)
        assert r.returncode == 0, r.stderr
        counts[px] = json.loads(r.stdout)["stats"]["one_sample"]
    assert counts == {"0": 0, "40": 0, "100000": 1}
    r = run_cli(["render", asset, "-o", tmp_path / "x.png", "--msaa-pixels", "-1"], tmp_path)
    assert r.returncode == 2 and "--msaa-pixels" in r.stderr and "Traceback" not in r.stderr
