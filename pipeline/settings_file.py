"""Reading a job settings file: JSON, or TOML by the ``.toml`` suffix, for ``bake --settings``
and ``batch --settings`` alike (the same document in either syntax)."""
from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from pipeline.errors import InputError, SettingsError


def read_settings_file(path: str | Path) -> dict[str, Any]:
    """The settings document (a dict) of a JSON or TOML file. A file that cannot be read or
    parsed is an ``InputError``, a document that is not a table/object a ``SettingsError``; both
    one line naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("settings file not found", path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read settings file ({getattr(exc, 'strerror', None) or exc})",
                            path) from None
    toml = path.suffix.lower() == ".toml"
    try:
        data = tomllib.loads(text) if toml else json.loads(text)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"not a valid {'TOML' if toml else 'JSON'} settings file ({first})",
                            path) from None
    if not isinstance(data, dict):
        raise SettingsError(f"settings must be a {'table' if toml else 'JSON object'}, "
                            f"not {type(data).__name__}", path)
    return data
