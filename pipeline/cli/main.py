"""The ``plantbake`` command line. Commands live in their own modules and are imported lazily,
so ``plantbake --help`` stays fast and a command pays only for what it imports."""
from __future__ import annotations

import importlib
import sys

import click

from pipeline import __version__
from pipeline.errors import PlantbakeError

# command name -> "module:attribute" of a click.Command. The renderer and jobs own their
# commands; this table is the one place that composes them into the CLI.
COMMANDS: dict[str, str] = {
    "doctor": "pipeline.cli.doctor:doctor",
    "example": "pipeline.cli.example:example",
    "inspect": "pipeline.cli.inspect:inspect_cmd",
    "plan": "pipeline.cli.plan:plan_cmd",
    "transfer": "pipeline.cli.transfer:transfer_cmd",
    "cluster": "pipeline.cli.cluster:cluster_cmd",
    "bake": "pipeline.cli.bake:bake_cmd",
    "forest": "pipeline.cli.forest:forest_cmd",
    "bench": "bench.cli:bench_group",
    "render": "renderer.cli:render_cmd",
    "compare": "renderer.cli:compare_cmd",
    "reference": "renderer.pathtrace.cli:reference_cmd",
    "view": "renderer.cli:view_cmd",
    "batch": "jobs.cli:batch_cmd",
    "worker": "jobs.cli:worker_cmd",
    "status": "jobs.cli:status_cmd",
}


class LazyGroup(click.Group):
    """A click group whose commands are imported on first use from a {name: "module:attr"}
    table; a command whose module cannot be imported shows up as unavailable, with the reason."""

    table: dict[str, str] = COMMANDS
    kind = "command"

    def list_commands(self, ctx):
        return sorted(self.table)

    def get_command(self, ctx, name):
        target = self.table.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:  # not built yet / broken install
            kind = self.kind

            @click.command(name=name, help=f"(unavailable: {exc})")
            def unavailable():
                raise click.ClickException(f"{kind} '{name}' is unavailable: {exc}")

            return unavailable


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="plantbake")
def cli():
    """plantbake: plant models -> relightable billboard-cloud USD assets, and a forest renderer."""


def main(argv: list[str] | None = None) -> None:
    try:
        cli.main(args=argv, prog_name="plantbake", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("plantbake: aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except PlantbakeError as exc:
        click.echo(f"plantbake: error: {exc.line()}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("plantbake: interrupted", err=True)
        sys.exit(130)
    sys.exit(0)


if __name__ == "__main__":
    main()
