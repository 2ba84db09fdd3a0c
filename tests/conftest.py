"""Shared fixtures: a private data home per test, and small real manifests built once."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder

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


@pytest.fixture(scope="session")
def install_plugin(
    tmp_path_factory: pytest.TempPathFactory,
) -> Callable[[str, dict[str, str]], Path]:
    """Install a tiny distribution for real (pip, offline) into its own site folder; returns the
    folder, to put on ``sys.path`` / ``PYTHONPATH``. ``files``: name -> text (dedented)."""

    def install(name: str, files: dict[str, str]) -> Path:
        src = tmp_path_factory.mktemp(f"{name}-src")
        for filename, text in files.items():
            (src / filename).write_text(textwrap.dedent(text))
        site = tmp_path_factory.mktemp(f"{name}-site")
        pip = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation"]
        pip += ["--no-index", "--quiet", "--target", str(site), str(src)]
        out = subprocess.run(pip, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            pytest.fail(f"installing the plug-in {name} failed:\n{out.stdout}\n{out.stderr}")
        return site

    return install
