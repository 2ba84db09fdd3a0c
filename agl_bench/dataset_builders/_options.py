"""Builder options declared once, as dataclass fields, from which the command-line flags, the
parsed values and the parameters recorded in the manifest are all derived.

A field made with :func:`option` carries its help text and two facts: ``record`` (the value
changes the manifest's content, so it is written under ``builder.params``) and ``scene`` (the
value changes a scene's derived files, so it is part of the resume-cache key). A field with
``help=None`` has no flag (``k``: the protocol's K). Flags are ``--name-with-dashes``; ``bool``
fields are switches; ``tuple[str, ...]`` fields take comma-separated values.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from functools import cache
from typing import Any

_MISSING: Any = dataclasses.MISSING


def option(
    default: Any = _MISSING,
    *,
    help: str | None,
    record: bool = True,
    scene: bool = False,
    choices: tuple[str, ...] | None = None,
    group: str = "",
    metavar: str | None = None,
    default_factory: Any = _MISSING,
    shown: str | None = None,
) -> Any:
    """A dataclass field that is also a command-line flag (see the module doc); ``shown`` is the
    default as ``--help`` says it, for a field whose default is resolved later (``0``: the
    track's)."""
    meta = {
        "help": help,
        "record": record,
        "scene": scene,
        "choices": choices,
        "group": group,
        "metavar": metavar,
        "shown": shown,
    }
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _options(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if "record" in f.metadata]


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _kind(hint: Any) -> type:
    """The scalar type of a field: ``int | None`` -> int; ``tuple[str, ...]`` -> tuple."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    origin = typing.get_origin(hint)
    if origin is tuple:
        return tuple
    if args and origin is not tuple:
        return _kind(args[0])
    return hint if isinstance(hint, type) else str


def _default_text(f: dataclasses.Field[Any]) -> str:
    if f.metadata.get("shown"):
        return f" (default {f.metadata['shown']})"
    if f.default is _MISSING or f.default is None or f.default is False:
        return ""
    return f" (default {f.default})"


def _comma_list(text: str) -> tuple[str, ...]:
    return tuple(sorted({part.strip() for part in text.split(",") if part.strip()}))


def add_option_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """One flag per :func:`option` field of ``cls``, grouped by the field's ``group``."""
    groups: dict[str, Any] = {"": parser}
    hints = _hints(cls)
    for f in _options(cls):
        help_text = f.metadata["help"]
        if help_text is None:
            continue
        group = f.metadata["group"]
        if group not in groups:
            groups[group] = parser.add_argument_group(group)
        target = groups[group]
        flag = "--" + f.name.replace("_", "-")
        kind = _kind(hints[f.name])
        kw: dict[str, Any] = {"dest": f.name, "help": help_text + _default_text(f)}
        if f.metadata["metavar"]:
            kw["metavar"] = f.metadata["metavar"]
        if kind is bool:
            target.add_argument(flag, action="store_true", **kw)
            continue
        required = f.default is _MISSING and f.default_factory is _MISSING
        kw["type"] = _comma_list if kind is tuple else kind
        if f.metadata["choices"]:
            kw["choices"] = f.metadata["choices"]
        target.add_argument(flag, required=required, default=None, **kw)


def options_from_args(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """Constructor keywords from parsed flags; a flag left out keeps the field's default."""
    out: dict[str, Any] = {}
    for f in _options(cls):
        if f.metadata["help"] is None or not hasattr(args, f.name):
            continue
        value = getattr(args, f.name)
        if value is None or (value is False and f.default is False):
            continue
        out[f.name] = value
    return out


def recorded(obj: Any, scene_only: bool = False) -> dict[str, Any]:
    """The ``record`` (or only the ``scene``) options of a builder instance, JSON-ready."""
    out: dict[str, Any] = {}
    for f in _options(type(obj)):
        if not f.metadata["record"] or (scene_only and not f.metadata["scene"]):
            continue
        value = getattr(obj, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out
