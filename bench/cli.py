"""``plantbake bench NAME``: lazily composed benchmark commands (one module per benchmark)."""
from __future__ import annotations

import importlib

import click

BENCHMARKS: dict[str, str] = {
    "transfer": "bench.transfer:cmd",
    "cluster": "bench.cluster:cmd",
    "bake": "bench.bake:cmd",
    "effects": "bench.effects:cmd",
    "render": "bench.render:cmd",
    "queue": "bench.queue:cmd",
    "accuracy": "bench.accuracy:cmd",
}


class _LazyBench(click.Group):
    def list_commands(self, ctx):
        return sorted(BENCHMARKS)

    def get_command(self, ctx, name):
        target = BENCHMARKS.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            @click.command(name=name, help=f"(unavailable: {exc})")
            def unavailable():
                raise click.ClickException(f"benchmark '{name}' is unavailable: {exc}")

            return unavailable


@click.group(cls=_LazyBench, name="bench")
def bench_group():
    """Benchmarks: figures printed as a table, and JSON written (--json-out)."""
