"""Atomic publishing of a finished output folder: the one place that puts a result in place.

    publish_dir(staged, final)

``staged`` is a complete folder on the same filesystem as ``final`` (a hidden sibling, or the
batch queue's stage folder under OUTDIR). A reader of ``final`` sees the old folder or the new
one, never a mixture and never a partial folder: when ``final`` already exists it is renamed
aside to a hidden ``.old-<name>-<hex>`` sibling (one atomic rename), the new folder is renamed
in, then the old one is deleted. If putting the new one in fails, the old one goes back.
Several publishers racing for one ``final`` (two workers that both finished a job after a
lease expiry) each see a consistent state: the loop retries while someone else keeps
replacing the folder, and gives up after a few rounds.

Used by ``pipeline.job.bake_asset`` (its ``.tmp-`` folder -> ``OUTDIR/<name>``) and by the
batch workers (``jobs.worker``: stage folder -> ``OUTDIR/<name>``).
"""
from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path

#: rounds of "move the old folder aside, put the new one in" before giving up
PUBLISH_ROUNDS = 5
OLD_PREFIX = ".old-"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def publish_dir(staged: str | os.PathLike, final: str | os.PathLike) -> Path:
    """Move the folder ``staged`` to ``final`` atomically, replacing an older ``final``.

    Returns ``final``. Raises OSError when the rename itself fails (other filesystem, no
    permission), after restoring the older ``final`` if one was moved aside.
    """
    staged, final = Path(staged), Path(final)
    for _ in range(PUBLISH_ROUNDS):
        if not os.path.lexists(final):
            try:
                os.rename(staged, final)
                return final
            except OSError:
                if not os.path.lexists(final):
                    raise
                continue  # someone published meanwhile: replace theirs below
        old = final.with_name(f"{OLD_PREFIX}{final.name}-{secrets.token_hex(4)}")
        try:
            os.rename(final, old)
        except FileNotFoundError:
            continue  # it went away meanwhile: try the plain rename again
        try:
            os.rename(staged, final)
        except BaseException:
            try:
                os.rename(old, final)
            except OSError:
                pass
            raise
        _remove(old)
        return final
    raise OSError(f"could not publish {final}: it keeps being replaced")
