"""Manifests: deterministic, immutable, atomic, verifiable, and episodes drawn per protocol."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from agl_bench.core.errors import ManifestError, ManifestExistsError
from agl_bench.core.protocol import Grid
from agl_bench.data.episodes import TaskSampler, draw_area_episodes
from agl_bench.data.manifest import load_manifest, manifest_id, parse_id, verify_manifest
from agl_bench.dataset_builders import synthetic as synthetic_builder
from agl_bench.dataset_builders.synthetic import SyntheticBuilder

TINY = {"grid": 5, "n_train": 2, "n_val": 1, "n_test": 2, "cell_px": 16}


def _tree(path: Path) -> dict[str, bytes]:
    return {p.relative_to(path).as_posix(): p.read_bytes() for p in path.rglob("*") if p.is_file()}


def test_two_builds_are_byte_identical(tmp_path: Path) -> None:
    a, _ = SyntheticBuilder(**TINY).build(tmp_path / "a", progress=False)
    b, _ = SyntheticBuilder(**TINY).build(tmp_path / "b", progress=False)
    assert _tree(a) == _tree(b)
    assert load_manifest(a).sha256 == load_manifest(b).sha256


def test_another_seed_gives_another_hash(tmp_path: Path) -> None:
    a, _ = SyntheticBuilder(**TINY).build(tmp_path / "a", progress=False)
    b, _ = SyntheticBuilder(**TINY, protocol_seed=1).build(tmp_path / "b", progress=False)
    assert load_manifest(a).sha256 != load_manifest(b).sha256


def test_manifest_json_has_the_protocol_keys(manifest_path: Path) -> None:
    doc = json.loads((manifest_path / "manifest.json").read_text())
    for key in ("schema_version", "dataset", "version", "grid", "splits", "sha256"):
        assert key in doc
    assert doc["dataset"] == "synthetic" and doc["version"] == 3
    assert doc["protocol"]["design"] == "balanced"
    assert doc["grid"] == {"rows": 5, "cols": 5}
    assert doc["protocol"]["distances"] == [4, 5, 6, 7, 8]
    assert set(doc["splits"]) == {"train", "val", "test"}


def test_rebuilding_the_same_version_is_a_no_op(tmp_path: Path) -> None:
    path, created = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    before = _tree(path)
    again, created_again = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    assert created and not created_again and again == path
    assert _tree(path) == before


def test_a_version_is_immutable(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    before = _tree(path)
    with pytest.raises(ManifestExistsError, match="--version 4"):
        SyntheticBuilder(**TINY, world_seed=7).build(tmp_path, progress=False)
    assert _tree(path) == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    bumped, created = SyntheticBuilder(**TINY, world_seed=7, version=4).build(tmp_path, False)
    assert created and bumped.name == "synthetic-5x5-v4"


def test_an_interrupted_build_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    real = synthetic_builder._render

    def failing(job: tuple[int, int, int, int]) -> object:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(synthetic_builder, "_render", failing)
    with pytest.raises(KeyboardInterrupt):
        SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_verify_names_the_first_file_that_differs(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    assert verify_manifest(path).ok
    image = sorted((path / "images" / "test").iterdir())[0]
    data = bytearray(image.read_bytes())
    data[-20] ^= 0xFF
    image.write_bytes(bytes(data))
    report = verify_manifest(path)
    assert not report.ok
    assert report.problems[0].startswith(f"images/test/{image.name}: sha256 differs")


def test_verify_reports_missing_and_unlisted_files(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    (path / "episodes" / "val.jsonl").unlink()
    (path / "stray.txt").write_text("x")
    problems = verify_manifest(path).problems
    assert "episodes/val.jsonl: missing" in problems
    assert "stray.txt: not listed in the manifest" in problems


def test_tampered_episodes_are_refused_on_load(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    file = path / "episodes" / "test.jsonl"
    file.write_text(file.read_text().replace('"start":[', '"start":[ ', 1))
    manifest = load_manifest(path)
    with pytest.raises(ManifestError, match="modified after it was built"):
        manifest.episodes("test")


def test_edited_manifest_json_is_refused(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    doc = json.loads((path / "manifest.json").read_text())
    doc["protocol"]["k"] = 6
    (path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ManifestError, match="does not match its own sha256"):
        load_manifest(path)


def test_truncated_manifest_json_is_refused(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    text = (path / "manifest.json").read_text()
    (path / "manifest.json").write_text(text[: len(text) // 2])
    with pytest.raises(ManifestError, match=r"manifest.json is not valid JSON"):
        load_manifest(path)


def test_other_schema_version_is_refused(tmp_path: Path) -> None:
    path, _ = SyntheticBuilder(**TINY).build(tmp_path, progress=False)
    doc = json.loads((path / "manifest.json").read_text())
    doc["schema_version"] = 99
    (path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(ManifestError, match="schema_version=99"):
        load_manifest(path)


def test_missing_manifest_says_how_to_build(tmp_path: Path) -> None:
    with pytest.raises(ManifestError, match="agl-bench build"):
        load_manifest(tmp_path / "nothing")


def test_k_episodes_per_area_and_distance(manifest_path: Path) -> None:
    m = load_manifest(manifest_path)
    episodes = m.episodes("test")
    assert len(episodes) == 6 * 5 * 5
    for area_id in m.areas("test"):
        mine = [e for e in episodes if e.area_id == area_id]
        assert sorted({e.distance for e in mine}) == [4, 5, 6, 7, 8]
        assert all(sum(e.distance == c for e in mine) == 5 for c in range(4, 9))
    assert len({e.episode_id for e in episodes}) == len(episodes)
    assert m.episodes("test") == episodes  # never re-drawn


def test_episode_streams_depend_on_area_and_distance_only() -> None:
    grid = Grid.square(5)
    a = draw_area_episodes(grid, "area-a", "test", (4, 5, 6), k=5, seed=0)
    alone = draw_area_episodes(grid, "area-a", "test", (6,), k=5, seed=0)
    assert [e for e in a if e.distance == 6] == alone
    assert a != draw_area_episodes(grid, "area-b", "test", (4, 5, 6), k=5, seed=0)
    assert a != draw_area_episodes(grid, "area-a", "test", (4, 5, 6), k=5, seed=1)


def test_adding_areas_does_not_change_the_others(tmp_path: Path) -> None:
    """Independent draws (versions 1-2): an area's episodes depend on its id alone. A balanced
    design spreads every pair over the whole split, so there another area count is another
    design (the areas themselves stay: the world numbers them train first)."""
    old = {**TINY, "version": 2}
    small, _ = SyntheticBuilder(**{**old, "n_test": 2}).build(tmp_path / "s", progress=False)
    large, _ = SyntheticBuilder(**{**old, "n_test": 3}).build(tmp_path / "l", progress=False)
    a, b = load_manifest(small).episodes("test"), load_manifest(large).episodes("test")
    assert a == b[: len(a)]
    small, _ = SyntheticBuilder(**{**TINY, "n_test": 2}).build(tmp_path / "bs", progress=False)
    large, _ = SyntheticBuilder(**{**TINY, "n_test": 3}).build(tmp_path / "bl", progress=False)
    ms, ml = load_manifest(small), load_manifest(large)
    assert list(ms.areas("test")) == list(ml.areas("test"))[:2]
    assert ms.episodes("test") != ml.episodes("test")[: len(ms.episodes("test"))]


def test_splits_are_by_scene(manifest_path: Path) -> None:
    m = load_manifest(manifest_path)
    scenes = [set(a.scene for a in m.areas(s).values()) for s in ("train", "val", "test")]
    assert not (scenes[0] & scenes[1] or scenes[0] & scenes[2] or scenes[1] & scenes[2])


def test_training_tasks_are_distance_uniform() -> None:
    import numpy as np

    sampler = TaskSampler(Grid.square(5))
    starts, goals = sampler.sample_batch(np.random.default_rng(0), 80_000)
    d = np.abs(starts - goals).sum(axis=1)
    counts = np.bincount(d, minlength=9)[1:]
    assert counts.min() > 0.9 * 10_000 and counts.max() < 1.1 * 10_000
    s, g, c = sampler.sample(np.random.default_rng(1))
    assert abs(s[0] - g[0]) + abs(s[1] - g[1]) == c


def test_id_grammar_round_trips() -> None:
    grid = Grid.square(10)
    text = manifest_id("synthetic", grid, 3)
    assert text == "synthetic-10x10-v3"
    assert parse_id(text) == (None, "synthetic-10x10", 3)
    assert parse_id("lab/masa-5x5-v1") == ("lab", "masa-5x5", 1)


def test_copy_of_a_manifest_loads_anywhere(tmp_path: Path, manifest_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(manifest_path, copy)
    assert load_manifest(copy).sha256 == load_manifest(manifest_path).sha256
    assert verify_manifest(copy).ok


def test_parallel_and_serial_builds_are_identical(tmp_path: Path) -> None:
    params = {"grid": 5, "n_train": 14, "n_val": 1, "n_test": 2, "cell_px": 16}
    serial, _ = SyntheticBuilder(**params, workers=1).build(tmp_path / "s", progress=False)
    parallel, _ = SyntheticBuilder(**params, workers=2).build(tmp_path / "p", progress=False)
    assert _tree(serial) == _tree(parallel)
