"""The embedding cache: hit, miss, invalidation, corruption and two runs at once."""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from fakes import FakeEncoder, encode_calls

import agl_bench
from agl_bench.data.areas import AreaStore
from agl_bench.data.cache import EmbeddingCache, SplitEmbeddings, cache_root
from agl_bench.data.manifest import Manifest, load_manifest
from agl_bench.run.wrappers import EmbeddingObservation


def test_miss_then_hit_encodes_nothing(enc_manifest: Manifest, tmp_path: Path) -> None:
    log = tmp_path / "log"
    first = EmbeddingCache(FakeEncoder(log=log))
    cells = first.cells(enc_manifest, "test")
    assert first.misses == 1 and first.encoded == 2 * 25
    assert cells.vectors.dtype == np.float16 and isinstance(cells.vectors, np.memmap)
    second = EmbeddingCache(FakeEncoder(log=log))
    again = second.cells(enc_manifest, "test")
    assert second.encoded == 0 and second.hits == 1 and second.misses == 0
    np.testing.assert_array_equal(np.asarray(cells.vectors), np.asarray(again.vectors))
    # the default root is under the data home, keyed by encoder id and manifest hash
    folder = cache_root() / FakeEncoder().encoder_id / enc_manifest.sha256
    assert (folder / "test-observe.npy").is_file() and (folder / "test-observe.json").is_file()


def test_vectors_match_a_fresh_encoding(enc_manifest: Manifest) -> None:
    enc = FakeEncoder()
    cells = EmbeddingCache(enc).cells(enc_manifest, "test")
    area_id = next(iter(enc_manifest.areas("test")))
    raw = AreaStore(enc_manifest).cells(area_id)
    want = enc.encode_aerial(raw.reshape(-1, *raw.shape[2:])).reshape(5, 5, -1)
    np.testing.assert_allclose(cells.area(area_id).astype(np.float32), want, atol=2e-3)
    got = cells.lookup(np.array([0, 0]), np.array([1, 4]), np.array([2, 0]))
    np.testing.assert_allclose(got, want[[1, 4], [2, 0]], atol=2e-3)


def test_other_encoder_or_manifest_never_serves_stale(
    enc_manifest: Manifest, other_manifest_path: Path
) -> None:
    a = EmbeddingCache(FakeEncoder(seed=0)).cells(enc_manifest, "test")
    other_encoder = EmbeddingCache(FakeEncoder(seed=1))
    b = other_encoder.cells(enc_manifest, "test")
    assert other_encoder.misses == 1 and other_encoder.encoded == 50
    assert not np.allclose(np.asarray(a.vectors), np.asarray(b.vectors))
    other = load_manifest(other_manifest_path)
    assert other.sha256 != enc_manifest.sha256
    cache = EmbeddingCache(FakeEncoder(seed=0))
    cache.cells(other, "test")
    assert cache.misses == 1 and cache.encoded == 50
    assert cache.manifest_folder(other) != cache.manifest_folder(enc_manifest)


@pytest.mark.parametrize("damage", ["truncate", "dtype", "index-keys", "index-missing"])
def test_damaged_files_are_recomputed(enc_manifest: Manifest, damage: str) -> None:
    enc = FakeEncoder()
    good = np.asarray(EmbeddingCache(enc).cells(enc_manifest, "val").vectors).copy()
    folder = EmbeddingCache(enc).manifest_folder(enc_manifest)
    npy, index = folder / "val-observe.npy", folder / "val-observe.json"
    if damage == "truncate":
        npy.write_bytes(npy.read_bytes()[:200])
    elif damage == "dtype":
        np.save(npy, good.astype(np.float32))
    elif damage == "index-keys":
        doc = json.loads(index.read_text())
        doc["encoder_id"] = "0" * 64
        index.write_text(json.dumps(doc))
    else:
        index.unlink()
    cache = EmbeddingCache(enc)
    again = cache.cells(enc_manifest, "val")
    assert cache.misses == 1 and cache.encoded == 50
    np.testing.assert_array_equal(np.asarray(again.vectors), good)


def test_texts_are_keyed_by_content(tmp_path: Path) -> None:
    enc = FakeEncoder()
    cache = EmbeddingCache(enc, tmp_path / "c")
    v = cache.texts(["a pond", "a church", "a pond"])
    assert cache.encoded == 2
    np.testing.assert_allclose(v[0], v[2])
    np.testing.assert_allclose(v[:2], enc.encode_text(["a pond", "a church"]), atol=2e-3)
    again = EmbeddingCache(enc, tmp_path / "c")
    w = again.texts(["a church", "a new text", "a pond"])
    assert again.encoded == 1
    np.testing.assert_allclose(w[[0, 2]], v[[1, 0]])
    files = sorted(p.name for p in (tmp_path / "c" / enc.encoder_id / "texts").glob("*.npy"))
    assert len(files) == 1  # the superseded file is removed


def _worker(args: tuple[str, str, str, str]) -> list[float]:
    manifest_path, root, log, split = args
    enc = FakeEncoder(log=Path(log), delay=0.3)
    cells = EmbeddingCache(enc, root).cells(load_manifest(manifest_path), split)
    texts = EmbeddingCache(enc, root).texts([f"text {i}" for i in range(5)])
    return [float(np.asarray(cells.vectors, np.float32).sum()), float(texts.sum())]


def test_two_runs_at_once_encode_once_and_agree(enc_manifest_path: Path, tmp_path: Path) -> None:
    log, root = tmp_path / "log", tmp_path / "cache"
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(3) as pool:
        sums = pool.map(_worker, [(str(enc_manifest_path), str(root), str(log), "test")] * 3)
    assert sums[0] == sums[1] == sums[2]
    # each (split, text set) encoded once in all: 2 areas of cells + one text batch
    assert encode_calls(log) == 2 + 1
    assert not list(root.rglob("*.tmp"))


def test_split_embeddings_for_batches(enc_manifest: Manifest) -> None:
    emb = SplitEmbeddings(EmbeddingCache(FakeEncoder()), enc_manifest, "test", "text")
    episode = enc_manifest.episodes("test")[0]
    gr, gc = episode.goal
    text = AreaStore(enc_manifest).text(episode.area_id, gr, gc)
    np.testing.assert_allclose(emb.goal(episode), FakeEncoder().encode_text([text])[0], atol=2e-3)


def test_text_goals_encode_the_episodes_goals_only(enc_manifest: Manifest, tmp_path: Path) -> None:
    """A split with fixed episodes needs the texts of their goal cells, not of every cell (on the
    search track's test split: at most 2,500 of 32,000)."""
    log = tmp_path / "log"
    cache = EmbeddingCache(FakeEncoder(log=log))
    SplitEmbeddings(cache, enc_manifest, "test", "aerial")  # the cells, cached first
    for p in log.iterdir():
        p.unlink()
    emb = SplitEmbeddings(cache, enc_manifest, "test", "text")
    store = AreaStore(enc_manifest)
    goals = {store.text(e.area_id, *e.goal) for e in enc_manifest.episodes("test")}
    encoded = sum(int(p.read_text()) for p in log.iterdir() if p.read_text())
    cells = sum(len(a.cell_text or ()) for a in enc_manifest.areas("test").values())
    assert encoded == len(goals) < cells
    for e in enc_manifest.episodes("test")[:5]:  # and each goal reads the vector of its text
        want = FakeEncoder().encode_text([store.text(e.area_id, *e.goal)])[0]
        np.testing.assert_allclose(emb.goal(e), want, atol=2e-3)


def test_wrapper_swaps_pixels_for_cached_vectors(enc_manifest_path: Path) -> None:
    enc = FakeEncoder()
    env = gym.make(agl_bench.ENV_ID, manifest=enc_manifest_path, split="test")
    wrapped = EmbeddingObservation(env, enc)
    obs, info = wrapped.reset(seed=0)
    assert wrapped.observation_space.contains(obs)
    assert obs["patch"].shape == (8,) and obs["goal"].shape == (8,)
    task = wrapped.base.task
    cells = AreaStore(load_manifest(enc_manifest_path)).cells(task.area_id)
    r, c = task.start
    np.testing.assert_allclose(obs["patch"], enc.encode_aerial(cells[r, c][None])[0], atol=2e-3)
    gr, gc = task.goal
    np.testing.assert_allclose(obs["goal"], enc.encode_aerial(cells[gr, gc][None])[0], atol=2e-3)
    calls = enc.calls
    for _ in range(5):
        obs, *_ = wrapped.step(int(np.flatnonzero(info["action_mask"])[0]))
    assert enc.calls == calls  # steps read the cache, never the encoder
    text_env = EmbeddingObservation(
        gym.make(agl_bench.ENV_ID, manifest=enc_manifest_path, split="test", modality="text"), enc
    )
    obs, _ = text_env.reset(seed=1)
    assert obs["goal"].shape == (8,)
