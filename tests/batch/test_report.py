"""``plantbake report``: a real batch (3 tiny plants, 1 corrupt file, real worker), the report
built from it, and the page checked in a real headless Chromium (Debian chromium +
chromium-driver through Selenium): cards, the failure row, sorting by error, filtering, lazy
images that load, no console errors. Plus the thumbnail cache and bad input."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from selenium.webdriver.support.ui import WebDriverWait

from jobs.report import build_report
from jobs.report.browser import headless_chromium
from jobs.report.collect import reference_figures

PLANTS = {"grass": ("grass", 150), "shrub": ("shrub", 200), "tree": ("broadleaf", 300)}
TINY = {"quality": "draft", "bake": {"target_texels": 16384, "supersample": 2}}
SIZE = 64


def _cli(*args, check=True, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)],
                          capture_output=True, text=True, check=check, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def batch_out(tmp_path_factory):
    """OUTDIR of a finished batch: three good plants, one corrupt OBJ; the tree carries a
    compare.json against a path-traced reference."""
    root = tmp_path_factory.mktemp("report")
    lib, out = root / "lib", root / "out"
    lib.mkdir()
    for name, (kind, size) in PLANTS.items():
        _cli("example", kind, "-o", lib / f"{name}.obj", "--size", size)
    (lib / "broken.obj").write_text("v 1 2 x\nf 1 2 9\n")
    (root / "settings.json").write_text(json.dumps(TINY))
    done = _cli("batch", lib, "-o", out, "--settings", root / "settings.json", "-j", "1",
                check=False)
    assert done.returncode == 1, done.stderr  # local workers; exit 1: the corrupt file failed
    # the real path-traced comparison (Mitsuba, the `reference` extra), tiny: its JSON beside
    # the asset as compare.json; it writes tree_reference.png beside the asset itself
    ref = _cli("compare", out / "tree" / "tree.usda", "--reference", "pathtraced", "--views", "1",
               "--times", "12:00", "--size", "64x64", "--spp", "8", "--json", "-q")
    (out / "tree" / "compare.json").write_text(ref.stdout)
    return out


def test_reference_figures_tolerant(tmp_path):
    (tmp_path / "compare.json").write_text(json.dumps(
        {"overall": {"flip_mean": 0.2, "flip_mean_plant": 0.31, "coverage": 0.8},
         "original": {"flip_mean_plant": 0.1, "luminance": 0.5},
         "billboards": {"luminance": 0.6}}))
    ref, warnings = reference_figures(tmp_path)
    assert (ref["flip"], ref["coverage"], ref["luminance"]) == (0.31, 0.8, 0.6) and not warnings
    (tmp_path / "compare.json").write_text("{not json")
    ref, warnings = reference_figures(tmp_path)
    assert ref == {} and "compare.json" in warnings[0]
    (tmp_path / "compare.json").unlink()
    assert reference_figures(tmp_path) == ({}, [])


def test_report_in_browser(batch_out, tmp_path):
    rep = tmp_path / "rep"
    summary = build_report(batch_out, rep, size=SIZE)
    assert summary["assets"] == 3 and summary["failed"] == 1
    assert summary["thumbnails"]["rendered"] + summary["thumbnails"]["cached"] == 3
    index = json.loads((rep / "index.json").read_text())
    errors = {a["name"]: a["error"] for a in index["assets"]}
    truth = json.loads((batch_out / "tree" / "compare.json").read_text())["overall"]["1"]["billboards"]
    tree = next(a for a in index["assets"] if a["name"] == "tree")
    assert errors["tree"] == truth["flip"] and tree["error_source"] == "pathtraced"
    assert tree["reference"]["luminance"] == truth["luminance_ratio"]
    assert tree["reference_images"] == ["thumbs/tree/tree_reference.png"]
    assert all(a["error_source"] == "mesh" and 0 < a["error"] < 1
               for a in index["assets"] if a["name"] != "tree")
    worst_first = sorted(errors, key=lambda n: -errors[n])

    driver = headless_chromium()
    try:
        driver.get((rep / "index.html").as_uri())
        assert driver.execute_script("return document.body.dataset.ready") == "1"
        by_css = lambda sel: driver.find_elements("css selector", sel)  # noqa: E731
        # card bodies are filled as they come near the viewport: all three are near
        WebDriverWait(driver, 10).until(lambda d: len(by_css("article.card[data-filled]")) == 3)
        cards = by_css("article.card")
        assert sorted(c.get_attribute("data-name") for c in cards) == sorted(PLANTS)
        assert len(by_css("article.card img[loading='lazy']")) == 3 * 8 + 1  # + the reference
        card = driver.find_element("id", "card-tree")
        text = card.text
        assert f"FLIP {truth['flip']:.4f} (noise floor {truth['flip_floor']:.3f})" in text
        assert "vs pathtraced" in text and f"luminance {truth['luminance_ratio']:.3f}" in text
        assert "effect plan" in text and "peak memory" in text
        assert len(card.find_elements("css selector", ".refs img")) == 1
        failed = by_css("#failed tr.failed-row")
        assert [r.get_attribute("data-name") for r in failed] == ["broken"]
        assert "broken.obj" in failed[0].text and "vertex 1" in failed[0].text

        def order():
            return [r.get_attribute("data-name") for r in by_css("#assets tbody tr.asset-row")
                    if r.is_displayed()]

        assert order() == worst_first  # worst image error first
        driver.find_element("css selector", "#assets th[data-key='error']").click()
        assert order() == worst_first[::-1]
        driver.find_element("css selector", "#assets th[data-key='triangles_in']").click()
        tris = {a["name"]: a["triangles_in"] for a in index["assets"]}
        assert order() == sorted(tris, key=lambda n: -tris[n])
        box = driver.find_element("id", "filter")
        box.send_keys("shrub")
        assert order() == ["shrub"]
        assert [c.get_attribute("data-name") for c in by_css("article.card") if c.is_displayed()] == ["shrub"]
        box.clear()
        box.send_keys(" ")  # an input event with an empty query shows everything again
        assert len(order()) == 3
        # lazy images load once scrolled to: real decoded pixels of the rendered size
        driver.execute_script("document.getElementById('card-grass').scrollIntoView()")
        driver.set_script_timeout(20)
        widths = driver.execute_async_script("""
            var done = arguments[arguments.length - 1];
            var imgs = Array.from(document.querySelectorAll('#card-grass img'));
            Promise.all(imgs.map(i => i.complete ? 0 : new Promise(r => { i.onload = i.onerror = r; })))
              .then(() => done(imgs.map(i => i.naturalWidth)));""")
        assert widths == [SIZE] * 8
        driver.save_screenshot(str(tmp_path / "report.png"))
        logs = driver.get_log("browser")
        assert not [e for e in logs if e["level"] in ("SEVERE", "WARNING")], logs
    finally:
        driver.quit()


def test_thumbnail_cache_rerenders_only_what_changed(batch_out, tmp_path):
    build_report(batch_out, tmp_path / "a", size=SIZE)
    again = build_report(batch_out, tmp_path / "a", size=SIZE)
    assert again["thumbnails"] == {"rendered": 0, "cached": 3, "skipped": 0, "failed": 0}
    shrub_jpg = next((batch_out / "shrub" / ".report").glob("*/near-0900-billboards.jpg"))
    before = shrub_jpg.stat().st_mtime_ns
    manifest = batch_out / "grass" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["seconds_total"] = m["seconds_total"] + 1.0  # what a re-bake changes
    manifest.write_text(json.dumps(m))
    third = build_report(batch_out, tmp_path / "a", size=SIZE)
    assert third["thumbnails"]["rendered"] == 1 and third["thumbnails"]["cached"] == 2
    assert shrub_jpg.stat().st_mtime_ns == before
    assert len(list((batch_out / "grass" / ".report").iterdir())) == 1  # the stale key went
    no_render = build_report(batch_out, tmp_path / "b", size=SIZE + 8, render=False)
    assert no_render["thumbnails"]["skipped"] == 3


def test_report_cli_bad_input(batch_out, tmp_path):
    plain = tmp_path / "plain"
    plain.mkdir()
    r = _cli("report", plain, "-o", tmp_path / "r1", check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "not a batch output folder" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "r1").exists()
    bad = tmp_path / "badout"
    (bad / "x").mkdir(parents=True)
    (bad / "x" / "manifest.json").write_text("{truncated")
    r = _cli("report", bad, "-o", tmp_path / "r2", check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "manifest.json" in r.stderr and not (tmp_path / "r2").exists()
    r = _cli("report", batch_out, "-o", tmp_path / "r3", "--json", "--size", SIZE)
    assert json.loads(r.stdout)["failed"] == 1 and (tmp_path / "r3" / "index.html").is_file()
    r = _cli("report", batch_out, "-o", tmp_path / "r3", "--size", SIZE)  # progress on stderr
    assert [line.split(":")[0] for line in r.stderr.splitlines()] == \
        ["thumbnails 1/3", "thumbnails 2/3", "thumbnails 3/3"] and "(cached)" in r.stderr
    assert "3 asset(s), 1 failed" in r.stdout
