"""Shared fixtures: a private data home per test, and small real manifests built once."""

from __future__ import annotations

from pathlib import Path

import pytest

from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.manifest import Manifest, load_manifest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(autouse=True)
def _data_home(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> Path:
    """Point the data home at a temporary folder and run in another: no test touches the user's
    home or the folder pytest was started in (a user's own `results.json` there, written by the
    README's first command, must neither break a test nor be overwritten by one)."""
    home = tmp_path / "agl-home"
    monkeypatch.setenv("AGL_BENCH_HOME", str(home))
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))  # not in tmp_path: tests may list that
    return home


@pytest.fixture(scope="session")
def small_builder() -> SyntheticBuilder:
    return SyntheticBuilder(grid=5, n_train=4, n_val=3, n_test=6, cell_px=32)


@pytest.fixture(scope="session")
def manifest_path(
    tmp_path_factory: pytest.TempPathFactory, small_builder: SyntheticBuilder
) -> Path:
    root = tmp_path_factory.mktemp("manifests")
    path, created = small_builder.build(root, progress=False)
    assert created
    return path


@pytest.fixture()
def manifest(manifest_path: Path) -> Manifest:
    return load_manifest(manifest_path)


@pytest.fixture(scope="session")
def manifest10_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("manifests10")
    path, _ = SyntheticBuilder(grid=10, n_train=1, n_val=1, n_test=2, cell_px=16).build(
        root, progress=False
    )
    return path
