"""``plantbake transfer INPUT -o OUT.npz``: Monte Carlo SH transfer of a plant, per vertex."""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import click

from pipeline.cli.common import load_clean
from pipeline.errors import SettingsError


def _progress(frac: float, what: str) -> None:
    sys.stderr.write(f"\r  {what}: {100 * frac:5.1f} %")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()


@click.command(name="transfer")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Output .npz (coeffs (V,S,K,C) float32, bands, effects, stats; bounce (V,S,K,4) "
                   "with interreflection).")
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default="opencl", show_default=True)
@click.option("--samples", type=int, default=1024, show_default=True, help="Rays per sample point in all (two-sided leaves: half about +n, half about -n).")
@click.option("--bands", type=int, default=3, show_default=True, help="SH bands (2 = 4 coefficients).")
@click.option("--effects", default="shadowing,translucency", show_default=True,
              help="Comma list of shadowing, translucency, interreflection.")
@click.option("--bounces", type=int, default=None,
              help="Interreflection bounces (default 2 when interreflection is listed).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--one-sided", is_flag=True, help="No back-side transfer for double-sided faces.")
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as JSON.")
def transfer_cmd(input_path, output, backend, samples, bands, effects, bounces, seed, one_sided, as_json):
    """Compute the SH transfer of INPUT (OBJ/glTF/...) and write it to OUT.npz."""
    import numpy as np

    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.transfer.stage import EFFECTS, TransferSettings, compute_transfer

    names = [e.strip() for e in effects.split(",") if e.strip()]
    bad = [e for e in names if e not in EFFECTS]
    if bad:
        raise SettingsError(f"--effects: unknown effect(s) {', '.join(bad)} (use {', '.join(EFFECTS)})")
    ir = "interreflection" in names
    if bounces is None:
        bounces = 2 if ir else 0
    if not str(output).endswith(".npz"):
        raise SettingsError("--output must end in .npz", output)
    settings = TransferSettings(backend=backend, samples=samples, bands=bands,
                                shadowing="shadowing" in names, translucency="translucency" in names,
                                interreflection=ir, bounces=bounces if ir else 0, seed=seed,
                                two_sided=not one_sided, progress=None if as_json else _progress).validate()
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)  # a bad output path fails before the work
    plant = load_clean(input_path)
    tr = compute_transfer(plant, settings)
    stats = dict(tr.stats)
    stats["rays_per_second"] = stats["rays"] / max(stats.get("seconds_direct", 0) + stats.get("seconds_bounces", 0), 1e-9)
    # atomic: write beside, then rename (no partial output)
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=out.parent)
    os.close(fd)
    try:
        extra = {} if tr.bounce is None else {"bounce": tr.bounce}
        np.savez_compressed(tmp, coeffs=tr.coeffs, bands=tr.bands, samples=tr.samples, seed=tr.seed,
                            effects=np.array(tr.effects), backend=tr.backend, stats=json.dumps(stats), **extra)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    summary = {"input": input_path, "output": str(out), "shape": list(tr.coeffs.shape), **stats}
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"{input_path}: {stats['points']} points, {stats['rays']:,} rays, "
                   f"{stats['rays_per_second'] / 1e6:.2f} Mrays/s on {stats['device']}")
        click.echo(f"  bvh {stats['seconds_bvh']:.2f} s, direct {stats.get('seconds_direct', 0):.2f} s, "
                   f"bounces {stats.get('seconds_bounces', 0):.2f} s, total {stats['seconds_total']:.2f} s; "
                   f"effects {', '.join(tr.effects) or 'none'}; coeffs {tuple(tr.coeffs.shape)} -> {out}")
