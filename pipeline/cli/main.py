"""The ``plantbake`` command line. Commands live in their own modules and are imported lazily,
so ``plantbake --help`` stays fast and a command pays only for what it imports."""
from __future__ import annotations

import errno
import importlib
import sys
from pathlib import Path

import click

from pipeline import __version__
from pipeline import signals
from pipeline.errors import PlantbakeError, output_error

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
    "report": "jobs.report.cli:report_cmd",
}


class LazyGroup(click.Group):
    """A click group whose commands are imported on first use from a {name: "module:attr"}
    table. Modules are imported plainly: a broken install is ``plantbake doctor``'s to report."""

    table: dict[str, str] = COMMANDS

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except signals.Interrupted as exc:  # past click, which would turn it into Abort
            raise _SignalExit(exc) from None

    def list_commands(self, ctx):
        return sorted(self.table)

    def get_command(self, ctx, name):
        target = self.table.get(name)
        if target is None:
            return None
        module, attr = target.split(":")
        return getattr(importlib.import_module(module), attr)


class _SignalExit(BaseException):
    """Carries a ``signals.Interrupted`` past click (which catches KeyboardInterrupt, prints a
    blank line and raises Abort) to ``main``, which exits with 128 + the signal."""

    def __init__(self, interrupted: signals.Interrupted):
        super().__init__(str(interrupted))
        self.interrupted = interrupted


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="plantbake")
def cli():
    """plantbake: plant models -> relightable billboard-cloud USD assets, and a forest renderer."""


def main(argv: list[str] | None = None) -> None:
    signals.install()  # SIGINT / SIGTERM / SIGHUP unwind (clean-up runs), exit 128 + signal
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
    except (signals.Interrupted, _SignalExit) as exc:
        interrupted = getattr(exc, "interrupted", exc)
        click.echo(f"plantbake: interrupted ({interrupted})", err=True)
        sys.exit(interrupted.exit_code)
    except KeyboardInterrupt:
        click.echo("plantbake: interrupted", err=True)
        sys.exit(130)
    except OSError as exc:  # the system refused a file (full disk, read-only mount, permissions)
        writing = exc.errno in (errno.EEXIST, errno.ENOTDIR, errno.EROFS)  # only writes meet these
        click.echo(f"plantbake: error: {output_error(exc, Path('.'), writing).line()}", err=True)
        sys.exit(2)
    sys.exit(0)


if __name__ == "__main__":
    main()
