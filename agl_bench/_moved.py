"""Old import paths of modules that moved into the layered folders, kept working for a release.

``import agl_bench.manifest`` (say) still gives the module, now :mod:`agl_bench.data.manifest`
(the same object, so patching one patches the other), with a :class:`DeprecationWarning` naming
the new path. ``agl_bench.evaluate`` and ``agl_bench.reference`` are the API functions, not
modules: their modules moved to :mod:`agl_bench.run.evaluate` and
:mod:`agl_bench.score.reference` without an alias (an alias would replace the function).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType

#: Old module path -> new one.
MOVED: dict[str, str] = {
    "agl_bench.errors": "agl_bench.core.errors",
    "agl_bench.protocol": "agl_bench.core.protocol",
    "agl_bench.tracks": "agl_bench.core.tracks",
    "agl_bench.specs": "agl_bench.core.specs",
    "agl_bench.limits": "agl_bench.core.limits",
    "agl_bench.registry": "agl_bench.core.registry",
    "agl_bench.io": "agl_bench.data.io",
    "agl_bench.manifest": "agl_bench.data.manifest",
    "agl_bench.episodes": "agl_bench.data.episodes",
    "agl_bench.areas": "agl_bench.data.areas",
    "agl_bench.cache": "agl_bench.data.cache",
    "agl_bench.datasets": "agl_bench.data.datasets",
    "agl_bench.scoring": "agl_bench.score.scoring",
    "agl_bench.results": "agl_bench.score.results",
    "agl_bench.compare": "agl_bench.score.compare",
    "agl_bench.tables": "agl_bench.score.tables",
    "agl_bench.render": "agl_bench.score.render",
    "agl_bench.agents.base": "agl_bench.agent_api.base",
    "agl_bench.agents.check": "agl_bench.run.check",
    "agl_bench.env": "agl_bench.run.env",
    "agl_bench.wrappers": "agl_bench.run.wrappers",
    "agl_bench.isolation": "agl_bench.run.isolation",
    "agl_bench.agent_record": "agl_bench.run.agent_record",
    "agl_bench.runner": "agl_bench.run.runner",
    "agl_bench.reproduce": "agl_bench.run.reproduce",
    "agl_bench.api": "agl_bench.app.api",
    "agl_bench.cli": "agl_bench.app.cli",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target
        self.spec: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{spec.name} moved to {self.target}; import it from there "
            "(the old path goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        """The target module is already executed; the import system replaced its ``__spec__``
        with the alias's, so the module's own is put back."""
        module.__spec__ = self.spec


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
