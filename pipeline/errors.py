"""User-facing errors: one clear line naming the file and the problem, exit code 2."""
from __future__ import annotations

import errno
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


def output_error(exc: OSError, where: str | Path, writing: bool = True) -> PlantbakeError:
    """One-line error for an OS error: "disk full" (transient: another try may find space), a
    file standing where a folder is needed, or the system's reason ("cannot write output: ..."
    when ``writing``), naming the file concerned (else ``where``)."""
    path = exc.filename or where
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return PlantbakeError("disk full", path, transient=True)
    if writing and exc.errno in (errno.EEXIST, errno.ENOTDIR):
        return PlantbakeError("cannot write output: a file stands where a folder is needed", path)
    reason = exc.strerror or str(exc)
    return PlantbakeError(f"cannot write output: {reason}" if writing else reason, path)
