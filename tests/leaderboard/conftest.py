"""Fixtures of the leaderboard tests: a tiny real manifest, real results files, a fresh board."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
from lb_helpers import TINY

from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder
from agl_bench.leaderboard.submit import register_manifest
from agl_bench.run.runner import run_agent


@pytest.fixture(autouse=True)
def _private_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No test reads or writes the user's data home."""
    home = tmp_path / "agl-home"
    monkeypatch.setenv("AGL_BENCH_HOME", str(home))
    return home


@pytest.fixture(scope="session")
def lb_manifest_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lb-manifests")
    path, _ = SyntheticBuilder(**TINY).build(root, progress=False)
    return path


@pytest.fixture()
def lb_manifest(lb_manifest_path: Path) -> Manifest:
    return load_manifest(lb_manifest_path)


@pytest.fixture(scope="session")
def run_docs(lb_manifest_path: Path) -> dict[str, dict[str, Any]]:
    """Real results documents: random (2 trials, three seeds) and the privileged oracle."""
    m = load_manifest(lb_manifest_path)
    out: dict[str, dict[str, Any]] = {}
    for seed in (0, 10, 20):
        out[f"random{seed}"] = dict(run_agent("random", m, trials=2, seed=seed))
    out["oracle"] = dict(run_agent("oracle", m))
    return out


@pytest.fixture()
def docs(run_docs: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Copies a test may change."""
    return copy.deepcopy(run_docs)


@pytest.fixture()
def board(tmp_path: Path, lb_manifest: Manifest) -> Path:
    """A writable board: the packaged one plus the test manifest as a known dataset version."""
    path = tmp_path / "board" / "leaderboard.json"
    register_manifest(lb_manifest, path)
    return path
