"""agl-bench: a benchmark toolkit for active geo-localization (AGL).

Importing the package registers the gymnasium environment ``agl_bench/AGL-v0``. The Python API
(:mod:`agl_bench.api`: ``evaluate``, ``load_results``, ``submit``, ``register_manifest``,
``reference``, ``plot``, ``Results``) and ``SB3Agent`` are exported here and loaded on first use,
so ``import agl_bench`` stays light.
"""

from __future__ import annotations

import sys
import types
from typing import TYPE_CHECKING, Any

from agl_bench._version import __version__
from agl_bench.env import ENV_ID, register

register()

if TYPE_CHECKING:
    from agl_bench.agents.sb3 import SB3Agent
    from agl_bench.api import (
        Results,
        evaluate,
        load_results,
        plot,
        reference,
        register_manifest,
        submit,
    )

#: Public names loaded on first use: name -> module.
_LAZY = {
    "Results": "agl_bench.api",
    "evaluate": "agl_bench.api",
    "load_results": "agl_bench.api",
    "plot": "agl_bench.api",
    "reference": "agl_bench.api",
    "register_manifest": "agl_bench.api",
    "submit": "agl_bench.api",
    "SB3Agent": "agl_bench.agents.sb3",
}


#: API functions named like a submodule (``agl_bench.evaluate``, ``agl_bench.reference``): the
#: function is the package attribute; the module stays importable (``from agl_bench.evaluate
#: import ...``, ``sys.modules``).
_SHADOWED = frozenset({"evaluate", "reference"})


class _Package(types.ModuleType):
    def __setattr__(self, name: str, value: Any) -> None:
        # The import system binds a submodule on its parent after loading it; for the shadowed
        # names that would replace the API function, so the binding is skipped.
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'agl_bench' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "ENV_ID",
    "Results",
    "SB3Agent",
    "__version__",
    "evaluate",
    "load_results",
    "plot",
    "reference",
    "register_manifest",
    "submit",
]
