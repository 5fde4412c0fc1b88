"""User-facing errors: one clear line naming the file and the problem, exit code 2."""
from __future__ import annotations

from pathlib import Path


class PlantbakeError(Exception):
    """An error caused by the input or the settings, not by a bug.

    The CLI prints ``plantbake: error: <path>: <message>`` and exits with ``exit_code``; no
    traceback. ``transient`` marks errors worth retrying (batch queue), e.g. out of resources.
    """

    exit_code = 2

    def __init__(self, message: str, path: str | Path | None = None, transient: bool = False):
        self.path = str(path) if path is not None else None
        self.message = message
        self.transient = transient
        super().__init__(self.line())

    def line(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class InputError(PlantbakeError):
    """Corrupt, empty, unsupported or unsafe input file."""


class SettingsError(PlantbakeError):
    """Absurd or contradictory parameters."""
