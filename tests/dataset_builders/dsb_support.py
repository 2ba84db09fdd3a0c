"""Helpers of the real-data builder tests (a module of its own: ``conftest`` is not unique)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1].parent / "shared" / "data"


def load_generator(name: str) -> ModuleType:
    """The fixture generator ``data/<name>/data.py`` as a module."""
    path = HERE / "data" / name / "data.py"
    spec = importlib.util.spec_from_file_location(f"agl_fixture_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def shared(rel: str) -> Path:
    """A file of the shared real samples, or skip the test saying why."""
    path = SHARED / rel
    if not path.exists():
        pytest.skip(f"real sample {rel} not found under {SHARED} (a fresh clone has none)")
    return path


def shared_xbd(folder: Path, names: tuple[str, ...]) -> Path:
    """The real xBD samples ``names`` copied into ``folder/test/images`` (the official layout);
    returns ``folder``. Skips, saying why, when a sample is missing."""
    images = folder / "test" / "images"
    images.mkdir(parents=True)
    for name in names:
        (images / name).write_bytes(shared(f"xbd/{name}").read_bytes())
    return folder


def no_partial(root: Path) -> None:
    """Nothing half-written is left in a manifest root after a failed build."""
    leftovers = [p.name for p in root.glob(".*.partial")] if root.exists() else []
    assert not leftovers, leftovers
