"""One local Ray cluster for the whole test-suite (2 CPUs, no dashboard), and a tiny manifest.

Tests that need Ray take the ``ray_cluster`` fixture, which skips them (with the reason) when
the ``ray`` package cannot be imported; the rest of this folder runs without Ray.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agl_bench.dataset_builders.synthetic import SyntheticBuilder


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[Any]:
    try:
        import ray
    except ImportError as exc:
        pytest.skip(f'ray is not importable ({exc}); pip install "agl-bench[ray]"')
    import ray_helpers

    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, logging_level="warning", log_to_driver=False)
    # The test helpers (agents made to fail) travel to the workers by value.
    ray.cloudpickle.register_pickle_by_value(ray_helpers)
    yield ray
    if started:
        ray.shutdown()


@pytest.fixture(scope="session")
def dist_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 x 5, 3 test areas (three shards of one area on two workers), aerial and text goals."""
    root = tmp_path_factory.mktemp("dist-manifests")
    path, _ = SyntheticBuilder(grid=5, n_train=2, n_val=1, n_test=3, cell_px=32).build(
        root, progress=False
    )
    return path
