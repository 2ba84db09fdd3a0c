"""A no-change rebuild verifies the existing manifest instead of generating it again."""

from __future__ import annotations

from pathlib import Path

import pytest

import agl_bench.dataset_builders.synthetic as synthetic_module
from agl_bench.core.errors import ManifestError, ManifestExistsError
from agl_bench.data.manifest import load_manifest
from agl_bench.dataset_builders.synthetic import SyntheticBuilder


def test_unchanged_rebuild_renders_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    builder = SyntheticBuilder(grid=5, n_train=2, n_val=1, n_test=2, cell_px=16, workers=1)
    path, created = builder.build(tmp_path, progress=False)
    assert created
    first = load_manifest(path).sha256
    rendered: list[object] = []
    real = synthetic_module._render

    def counting(job: tuple[int, int, int, int, str]) -> object:
        rendered.append(job)
        return real(job)

    monkeypatch.setattr(synthetic_module, "_render", counting)
    assert builder.build(tmp_path, progress=False) == (path, False)
    assert rendered == []  # verified, not regenerated
    other = SyntheticBuilder(grid=5, n_train=2, n_val=1, n_test=2, cell_px=16, world_seed=1)
    with pytest.raises(ManifestExistsError, match="exists with other content"):
        other.build(tmp_path, progress=False)  # other options: generated, then refused
    assert len(rendered) == 5
    image = next(iter(sorted((path / "images" / "test").iterdir())))
    image.write_bytes(image.read_bytes()[:-1] + b"\x00")  # a damaged file is no shortcut
    with pytest.raises(ManifestError, match=r"is damaged \(images/test/.*remove the folder"):
        builder.build(tmp_path, progress=False)
    assert load_manifest(path).sha256 == first
