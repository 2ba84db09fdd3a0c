"""Fixtures for the learned-agent tests: a tiny manifest and a tiny numpy encoder."""

from __future__ import annotations

from pathlib import Path

import pytest
from agent_helpers import TinyEncoder

from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder


@pytest.fixture(scope="session")
def tiny_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("agent-manifests")
    builder = SyntheticBuilder(grid=5, n_train=4, n_val=2, n_test=2, cell_px=32)
    path, _ = builder.build(root, progress=False)
    return path


@pytest.fixture()
def tiny_manifest(tiny_manifest_path: Path) -> Manifest:
    return load_manifest(tiny_manifest_path)


@pytest.fixture()
def tiny_encoder() -> TinyEncoder:
    return TinyEncoder()
