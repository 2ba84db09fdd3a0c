"""Fixtures of the real-data builder tests: tiny real-format copies, generated once per session
by the seeded ``data/<dataset>/data.py`` scripts, and the shared real samples when present."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from dsb_support import load_generator


@pytest.fixture(scope="session")
def masa_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("masa-fixture")
    return load_generator("masa").generate(root)


@pytest.fixture(scope="session")
def xbd_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return load_generator("xbd").generate(tmp_path_factory.mktemp("xbd-fixture"))


@pytest.fixture(scope="session")
def mmgag_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return load_generator("mmgag").generate(tmp_path_factory.mktemp("mmgag-fixture"))


@pytest.fixture()
def masa_copy(masa_data: dict[str, Path], tmp_path: Path) -> Path:
    """A writable copy of the official-layout Masa fixture."""
    out = tmp_path / "masa-src"
    shutil.copytree(masa_data["official"], out)
    return out


@pytest.fixture()
def xbd_copy(xbd_data: Path, tmp_path: Path) -> Path:
    out = tmp_path / "xbd-src"
    shutil.copytree(xbd_data, out)
    return out


@pytest.fixture()
def mmgag_copy(mmgag_data: Path, tmp_path: Path) -> Path:
    out = tmp_path / "mmgag-src"
    shutil.copytree(mmgag_data, out)
    return out
