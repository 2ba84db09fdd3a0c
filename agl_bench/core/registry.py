"""A generic registry: register by decorator or by a lazy ``"package.module:Name"`` target.

Built-ins are listed as strings, so listing them imports no heavy backend; a target is imported
only when it is first resolved. Unknown names get a "did you mean" and the list of known names.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from agl_bench.core.errors import AglError, missing_extra, unknown

T = TypeVar("T")


@dataclass(frozen=True)
class Entry:
    name: str
    target: str
    summary: str
    origin: str  # "built-in" or the distribution that provides it


class Registry(Generic[T]):
    """Named objects of one kind.

    Args:
        kind: What the registry holds, for messages ("agent", "dataset").
        base: Optional class every resolved object must subclass (or be an instance of).
    """

    def __init__(self, kind: str, base: type | None = None) -> None:
        self.kind = kind
        self.base = base
        self._entries: dict[str, Entry] = {}
        self._loaded: dict[str, T] = {}

    def add(self, name: str, target: str, summary: str = "", origin: str = "built-in") -> None:
        """Register a lazy ``"module:attr"`` target under ``name``."""
        if ":" not in target:
            raise AglError(f"{self.kind} target {target!r} must look like 'package.module:Name'")
        old = self._entries.get(name)
        if old is not None and old.target != target:
            raise AglError(
                f"{self.kind} name {name!r} is taken twice: by {old.target} ({old.origin}) and "
                f"by {target} ({origin}); rename one of them"
            )
        self._entries[name] = Entry(name, target, summary, origin)

    def register(self, name: str, summary: str = "") -> Callable[[T], T]:
        """Decorator form: ``@registry.register("name")``."""

        def deco(obj: T) -> T:
            target = f"{obj.__module__}:{getattr(obj, '__qualname__', name)}"
            self.add(name, target, summary or (getattr(obj, "__doc__", "") or "").strip())
            self._loaded[name] = obj
            return obj

        return deco

    def names(self) -> list[str]:
        return sorted(self._entries)

    def entries(self) -> list[Entry]:
        return [self._entries[n] for n in self.names()]

    def entry(self, name: str) -> Entry:
        if name not in self._entries:
            raise unknown(self.kind, name, self._entries)
        return self._entries[name]

    def get(self, name: str) -> T:
        """Resolve ``name`` (importing its module on first use)."""
        entry = self.entry(name)
        if name not in self._loaded:
            module_name, _, attr = entry.target.partition(":")
            try:
                module = importlib.import_module(module_name)
                obj = module
                for part in attr.split("."):
                    obj = getattr(obj, part)
            except (ImportError, AttributeError) as exc:
                missing = missing_extra(exc)
                if missing is not None:
                    raise missing from exc
                raise AglError(
                    f"{self.kind} {name!r} ({entry.origin}) points at {entry.target}, which "
                    f"cannot be loaded: {exc}"
                ) from exc
            if self.base is not None and not (
                (isinstance(obj, type) and issubclass(obj, self.base)) or isinstance(obj, self.base)
            ):
                raise AglError(
                    f"{self.kind} {name!r} ({entry.target}) is not a {self.base.__name__}"
                )
            self._loaded[name] = obj  # type: ignore[assignment]
        return self._loaded[name]

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())
