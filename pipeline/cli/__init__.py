"""The ``plantbake`` command line: one thin module per command over shared option vocabularies."""
from pipeline.cli.main import COMMANDS, cli, main

__all__ = ["COMMANDS", "cli", "main"]
