from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder


@pytest.fixture(scope="session")
def enc_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("enc-manifests")
    path, _ = SyntheticBuilder(n_train=4, n_val=2, n_test=2, cell_px=32).build(root, progress=False)
    return path


@pytest.fixture()
def enc_manifest(enc_manifest_path: Path) -> Manifest:
    return load_manifest(enc_manifest_path)


@pytest.fixture(scope="session")
def other_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Same sizes, another world seed: another manifest sha256."""
    root = tmp_path_factory.mktemp("enc-manifests-2")
    builder = SyntheticBuilder(n_train=1, n_val=1, n_test=2, cell_px=32, world_seed=7)
    path, _ = builder.build(root, progress=False)
    return path
