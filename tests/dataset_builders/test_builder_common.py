"""Shared pieces of the real-data builders: splits, size policy, ordered parallel map, cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agl_bench.dataset_builders._common import (
    SceneCache,
    SceneError,
    SceneResult,
    cache_key,
    paper_splits,
    plan_fit,
    require,
    stream_results,
)
from agl_bench.errors import DependencyError


def test_paper_splits_are_70_15_15_and_seeded() -> None:
    scenes = [f"{i:08d}_15" for i in range(151)]
    split = paper_splits(scenes, seed=0)
    counts = {s: list(split.values()).count(s) for s in ("train", "val", "test")}
    assert counts == {"train": 105, "val": 23, "test": 23}
    assert paper_splits(reversed(scenes), seed=0) == split  # order of discovery does not matter
    assert paper_splits(scenes, seed=1) != split
    assert set(paper_splits(["a", "b"], 0).values()) == {"train", "test"}


def test_plan_fit() -> None:
    crop = plan_fit(1500, 1500, 5, 5, 300, "crop")
    assert crop.offset == (0, 0) and crop.resized == (1500, 1500)
    with pytest.raises(SceneError, match="too small for a 5x5 grid of 300 px cells"):
        plan_fit(901, 1182, 5, 5, 300, "crop")
    resize = plan_fit(1024, 1024, 5, 5, 300, "resize")
    assert resize.resized == (1500, 1500)
    with pytest.raises(SceneError, match="too small"):
        plan_fit(700, 2000, 5, 5, 300, "resize")  # would need > 2x enlargement
    t = plan_fit(120, 110, 5, 5, 20, "crop").transform((1.0, 0.0, 100.0, 0.0, -1.0, 500.0))
    assert t == (1.0, 0.0, 105.0, 0.0, -1.0, 490.0)
    image = np.arange(120 * 110 * 3, dtype=np.uint8).reshape(120, 110, 3)
    assert plan_fit(120, 110, 5, 5, 20, "resize").image(image).shape == (100, 100, 3)


def _square(x: int) -> int:
    return x * x


def test_stream_results_keeps_order_in_parallel() -> None:
    jobs = list(range(20))
    assert list(stream_results(_square, jobs, workers=1)) == [j * j for j in jobs]
    assert list(stream_results(_square, jobs, workers=2)) == [j * j for j in jobs]


def test_scene_cache_round_trip_and_damage(tmp_path: Path) -> None:
    cache = SceneCache(tmp_path)
    key = cache_key("masa", {"grid": 5}, "abc")
    assert cache_key("masa", {"grid": 6}, "abc") != key
    result = SceneResult("s", files={"image.jpg": b"pixels"}, record={"meta": {"x": 1}})
    cache.put(key, result)
    hit = cache.get(key, "s")
    assert hit is not None and hit.cached and hit.files == result.files
    (tmp_path / f"{key}.image.jpg").write_bytes(b"half")  # a damaged entry is a miss
    assert cache.get(key, "s") is None
    assert SceneCache(None).get(key, "s") is None


def test_missing_dependency_names_the_pip_command() -> None:
    with pytest.raises(DependencyError, match=r'pip install "agl-bench\[geo\]"'):
        require("surely_not_installed_mod", 'pip install "agl-bench[geo]"', "building Masa")
