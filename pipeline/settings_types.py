"""Type check of settings overrides against the annotations of a settings dataclass.

A settings file is plain JSON; ``check_types(stage, cls, overrides)`` refuses a value whose type
does not fit the field it overrides (``2.5`` for an ``int``, ``"64"`` for a number, an unknown
``Literal``), so a wrong type is a ``SettingsError`` before any stage runs rather than a failure
(or a silently odd result) in the middle of a bake. Value ranges stay with ``pipeline.limits``
and each settings class's own checks.
"""
from __future__ import annotations

import collections.abc
import types
import typing
from typing import Any

from pipeline.errors import SettingsError


def check_types(stage: str, cls, overrides: dict) -> None:
    """Every override must have the type its settings field declares (``2.5`` for an int, a
    string for a number, ... are SettingsErrors before any stage runs, not a failure mid-bake)."""
    hints = typing.get_type_hints(cls)
    for key, value in overrides.items():
        hint = hints.get(key, Any)
        if not _matches(value, hint):
            raise SettingsError(f"{stage}.{key} must be {_describe(hint)}, got {value!r}")


def _matches(v, t) -> bool:
    """``v`` (plain JSON) fits the annotation ``t``; unknown annotations accept anything."""
    origin, args = typing.get_origin(t), typing.get_args(t)
    if t is Any:
        return True
    if t is type(None):
        return v is None
    if origin in (typing.Union, types.UnionType):
        return any(_matches(v, a) for a in args)
    if origin is typing.Literal:
        return v in args
    if t is bool:
        return isinstance(v, bool)
    if t is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if t is float:
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if t is str:
        return isinstance(v, str)
    if origin in (tuple, list):
        if not isinstance(v, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(v) == len(args) and all(_matches(x, a) for x, a in zip(v, args))
        return not args or all(_matches(x, args[0]) for x in v)
    if origin is dict:
        return isinstance(v, dict) and (not args or all(
            _matches(k, args[0]) and _matches(x, args[1]) for k, x in v.items()))
    if origin is collections.abc.Callable:
        return callable(v)
    return True


def _describe(t) -> str:
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string",
             type(None): "null"}
    if t in names:
        return names[t]
    if origin in (tuple, list):
        return "a list"
    if origin is dict:
        return "a mapping"
    return str(t)
