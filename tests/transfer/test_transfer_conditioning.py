"""The transfer through files: rounding and rescaling of the coordinates (OBJ with 9 significant
digits) against the unmoved plant. Scale is exact (the local frame divides it out); translation
and rounding move the transfer only through the rays whose hit lies within the rounding of an
edge (each flips one of 64 rays of a vertex), so the change grows like sqrt(rounding), measured
in docs/transfer.md."""
import shutil

import numpy as np
import pytest

from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.load.dispatch import load_plant
from pipeline.transfer.stage import TransferSettings, compute_transfer

SETTINGS = TransferSettings(samples=64, bands=3, seed=7, shadowing=True, translucency=True)


def rewrite_obj(src, dst_dir, transform):
    """Copy OBJ + MTL + textures to dst_dir with every 'v' line transformed, 9 digits."""
    lines = src.read_text().splitlines()
    for f in src.parent.iterdir():
        if f.suffix.lower() in (".mtl", ".png", ".jpg"):
            shutil.copy(f, dst_dir / f.name)
    out = []
    for line in lines:
        if line.startswith("v "):
            p = transform(np.array([float(x) for x in line.split()[1:4]]))
            line = "v %.9g %.9g %.9g" % tuple(p)
        out.append(line)
    path = dst_dir / src.name
    path.write_text("\n".join(out) + "\n")
    return path


def transfer_of(path):
    return compute_transfer(cleanup_plant(load_plant(path)), SETTINGS).coeffs


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


@pytest.mark.slow
def test_scale_through_files_is_exact_and_rounding_is_small(shared_plants, tmp_path):
    src = shared_plants / "aspen_small.obj"
    ref = transfer_of(src)
    outs = {}
    for name, tf in (("nine", lambda p: p), ("milli", lambda p: p * 1e-3), ("kilo", lambda p: p * 1e3)):
        d = tmp_path / name
        d.mkdir()
        outs[name] = transfer_of(rewrite_obj(src, d, tf))
    # 9 significant digits are relative: scaled files round alike, and the frame divides scale out
    np.testing.assert_allclose(outs["milli"], outs["nine"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(outs["kilo"], outs["nine"], rtol=0, atol=1e-6)
    # rounding to 9 digits (~1e-9 of the size) flips only a handful of edge rays
    assert rel_rms(outs["nine"], ref) < 2e-3
