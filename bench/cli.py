"""``plantbake bench NAME``: lazily composed benchmark commands (one module per benchmark)."""
from __future__ import annotations

import click

from pipeline.cli.main import LazyGroup

BENCHMARKS: dict[str, str] = {
    "transfer": "bench.transfer:cmd",
    "cluster": "bench.cluster:cmd",
    "bake": "bench.bake:cmd",
    "effects": "bench.effects:cmd",
    "oracle": "bench.oracle:cmd",
    "conditioning": "bench.conditioning:cmd",
    "render": "bench.render:cmd",
    "queue": "bench.queue:cmd",
    "accuracy": "bench.accuracy:cmd",
    "ground-truth": "bench.ground_truth:cmd",
    "coverage": "bench.coverage:cmd",
    "report": "bench.report:cmd",
    "lod-density": "bench.lod_density:cmd",
    "sun-cost": "bench.sun_cost:cmd",
    "shadow-split": "bench.shadow_split:cmd",
    "part-light": "bench.part_light:cmd",
    "sun-spread": "bench.sun_spread:cmd",
    "hot-spot": "bench.hot_spot:cmd",
}


class _LazyBench(LazyGroup):
    table = BENCHMARKS


@click.group(cls=_LazyBench, name="bench")
def bench_group():
    """Benchmarks: figures printed as a table, and JSON written (--json-out)."""
