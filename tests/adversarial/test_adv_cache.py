"""A corrupted embedding cache is never served: flipped bytes, NaN vectors, permuted rows, an
index resealed over bad vectors, an encoder that returns NaN, and a manifest whose images were
edited after the build while the cache is warm."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agl_bench.core.errors import CacheError, ManifestError
from agl_bench.data import cache as cache_module
from agl_bench.data.cache import EmbeddingCache
from agl_bench.data.io import sha256_file
from agl_bench.data.manifest import load_manifest
from agl_bench.encoders.base import Encoder, l2_normalise


class TinyEncoder(Encoder):
    """Mean colour of each quadrant through a fixed projection; counts what it encodes."""

    name = "tiny"

    def __init__(self, nan: bool = False) -> None:
        self.proj = np.random.default_rng(0).normal(size=(12, 8))
        self.nan = nan
        self.items = 0

    @property
    def dim(self) -> int:
        return 8

    @property
    def encoder_id(self) -> str:
        return hashlib.sha256(b"tiny-adv-encoder").hexdigest()

    def config(self) -> dict[str, Any]:
        return {"encoder": self.name}

    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        self.items += len(patches)
        n, h, w, _ = patches.shape
        q = patches.reshape(n, 2, h // 2, 2, w // 2, 3).mean(axis=(2, 4)).reshape(n, 12) / 255.0
        out = l2_normalise(q @ self.proj)
        if self.nan:
            out[n // 2] = np.nan
        return out

    def encode_ground(self, photos: np.ndarray) -> np.ndarray:
        return self.encode_aerial(photos)

    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        self.items += len(texts)
        rows = [np.frombuffer(hashlib.sha256(t.encode()).digest()[:8], np.uint8) for t in texts]
        return l2_normalise(np.asarray(rows, dtype=np.float32) + 1.0)


@pytest.fixture()
def warm(manifest_path: Path, tmp_path: Path) -> tuple[Any, Path, np.ndarray]:
    """A manifest, the cache folder, and the clean test-split vectors (the cache is warm)."""
    cache_module._CHECKED.clear()  # a fresh process
    m = load_manifest(manifest_path)
    clean = np.array(EmbeddingCache(TinyEncoder(), tmp_path / "emb").cells(m, "test").vectors)
    return m, tmp_path / "emb", clean


def npy(root: Path, m: Any) -> Path:
    return root / TinyEncoder().encoder_id / m.sha256 / "test-observe.npy"


def rewrite(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as handle:
        np.save(handle, array)


def served(m: Any, root: Path) -> tuple[np.ndarray, int]:
    cache_module._CHECKED.clear()  # the next process
    enc = TinyEncoder()
    vectors = np.array(EmbeddingCache(enc, root).cells(m, "test").vectors)
    return vectors, enc.items


def test_a_warm_cache_is_read_without_encoding(warm: Any) -> None:
    m, root, clean = warm
    vectors, encoded = served(m, root)
    assert encoded == 0 and np.array_equal(vectors, clean)


def test_flipped_bytes_are_recomputed(warm: Any) -> None:
    m, root, clean = warm
    path = npy(root, m)
    data = bytearray(path.read_bytes())
    for i in range(200, len(data), 7):  # header intact, payload flipped
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    vectors, encoded = served(m, root)
    assert encoded == len(clean) and np.array_equal(vectors, clean)


def test_permuted_rows_are_recomputed(warm: Any) -> None:
    m, root, clean = warm
    rewrite(npy(root, m), clean[np.random.default_rng(1).permutation(len(clean))])
    vectors, encoded = served(m, root)
    assert encoded == len(clean) and np.array_equal(vectors, clean)


@pytest.mark.parametrize("reseal", [False, True])
def test_nan_vectors_are_recomputed_even_with_a_resealed_index(warm: Any, reseal: bool) -> None:
    m, root, clean = warm
    path = npy(root, m)
    rewrite(path, np.full_like(clean, np.nan))
    if reseal:  # the index now states the hash of the NaN file
        index_path = path.with_suffix(".json")
        index = json.loads(index_path.read_text())
        index["sha256"] = sha256_file(path)
        index_path.write_text(json.dumps(index))
    vectors, encoded = served(m, root)
    assert encoded == len(clean) and np.array_equal(vectors, clean)
    assert np.isfinite(vectors).all()


def test_an_index_without_a_hash_is_recomputed(warm: Any) -> None:
    m, root, clean = warm
    index_path = npy(root, m).with_suffix(".json")
    index = json.loads(index_path.read_text())
    del index["sha256"]
    index_path.write_text(json.dumps(index))
    _, encoded = served(m, root)
    assert encoded == len(clean)


def test_corrupt_text_vectors_are_recomputed(manifest_path: Path, tmp_path: Path) -> None:
    cache_module._CHECKED.clear()
    texts = ["a red roof", "a lake to the north", "a road"]
    clean = EmbeddingCache(TinyEncoder(), tmp_path).texts(texts)
    folder = tmp_path / TinyEncoder().encoder_id / "texts"
    stored = folder / json.loads((folder / "texts.json").read_text())["file"]
    rewrite(stored, np.full((3, 8), np.inf, dtype=np.float16))
    cache_module._CHECKED.clear()
    enc = TinyEncoder()
    again = EmbeddingCache(enc, tmp_path).texts(texts)
    assert enc.items == 3 and np.array_equal(again, clean)


def test_an_encoder_returning_nan_is_refused(manifest_path: Path, tmp_path: Path) -> None:
    m = load_manifest(manifest_path)
    with pytest.raises(CacheError, match="non-finite"):
        EmbeddingCache(TinyEncoder(nan=True), tmp_path).cells(m, "test")
    assert not list(tmp_path.rglob("*.npy"))


def test_an_image_edited_after_the_build_is_caught_with_a_warm_cache(
    warm: Any, manifest_path: Path, tmp_path: Path
) -> None:
    import shutil

    m, root, _ = warm
    copy = tmp_path / "copy" / manifest_path.name
    shutil.copytree(manifest_path, copy)
    tampered = load_manifest(copy)
    assert tampered.sha256 == m.sha256  # the cache key: the hash the manifest states
    first = next(iter(tampered.areas("test").values()))
    image = copy / str(first.image)
    data = bytearray(image.read_bytes())
    data[-20] ^= 0xFF
    image.write_bytes(bytes(data))
    cache_module._CHECKED.clear()
    with pytest.raises(ManifestError, match="changed after the build"):
        EmbeddingCache(TinyEncoder(), root).cells(tampered, "test")
