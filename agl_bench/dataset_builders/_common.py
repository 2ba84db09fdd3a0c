"""The types every real-data builder (Masa, xBD, MM-GAG) speaks, and its optional dependencies.

* :func:`require`: optional dependencies, imported inside functions so that ``agl-bench --help``
  stays fast;
* :class:`Scene`: one scene found on disk (its source files by role, relative to the dataset
  root), :class:`Skip`: one left out, with a reason;
* :class:`SceneError` and :class:`SceneResult`: what a worker raises or hands back per scene.

The rest lives beside it: the loop in :mod:`.base`, options in :mod:`._options`, workers and the
resume cache in :mod:`._run`, file listing in :mod:`._files`, pixels in :mod:`._images` and
:mod:`._geo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from agl_bench.core.errors import DependencyError

GEO_INSTALL = 'pip install "agl-bench[geo]"'
HF_INSTALL = 'pip install "agl-bench[hf]"'


# -- optional dependencies -------------------------------------------------------------------------
def require(module: str, install: str, why: str) -> ModuleType:
    """Import ``module`` or raise :class:`DependencyError` holding the ``pip install`` command."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DependencyError(
            f"{why} needs the Python package {module.split('.')[0]!r}, which is not installed "
            f"({exc}); install it with: {install}"
        ) from None


def require_geo(why: str) -> None:
    """Check that rasterio, shapely and pyproj import (the ``geo`` extra)."""
    for module in ("rasterio", "shapely", "pyproj"):
        require(module, GEO_INSTALL, why)


# -- scenes ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scene:
    """One scene found on disk.

    Attributes:
        scene: Scene id (unique in the dataset; its split is derived from it alone).
        files: Source files by role (``sat``, ``map``, ``pre``...), paths relative to the dataset
            root; each role also names the scene's source checksum (``<scene>/<role>``).
        split: The split the layout gives (official folders), or None.
        info: Dataset facts the worker needs besides the files (JSON values).
    """

    scene: str
    files: dict[str, str]
    split: str | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Skip:
    """A scene left out. ``reason`` goes into the manifest, so it names files by their name alone
    (never a folder of one layout, never an absolute path, never a library message); ``detail``
    (paths relative to the dataset root, the library's message) is printed in the report only."""

    scene: str
    reason: str
    detail: str = ""

    def record(self) -> dict[str, str]:
        return {"scene": self.scene, "reason": self.reason}


class SceneError(Exception):
    """A scene that cannot be used; ``reason`` and ``detail`` as in :class:`Skip`."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


@dataclass
class SceneResult:
    """What a worker returns for one scene.

    Attributes:
        scene: Scene id.
        files: Derived files by short name (``image.jpg``...), stored into the manifest.
        record: Builder-specific JSON facts (area meta, sizes...).
        sources: Source checksums by source name (``<scene>/<role>``).
        skipped: Why the scene was left out (recorded in the manifest), or None.
        detail: Library message behind a skip, for the report only.
        warnings: Facts a user should know about a built scene (recorded in the manifest).
        cached: True when the result came from the resume cache.
    """

    scene: str
    files: dict[str, bytes] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)
    skipped: str | None = None
    detail: str = ""
    warnings: list[str] = field(default_factory=list)
    cached: bool = False


def skip(scene: str, error: SceneError, sources: dict[str, str] | None = None) -> SceneResult:
    return SceneResult(
        scene=scene, sources=dict(sources or {}), skipped=error.reason, detail=error.detail
    )
