"""An on-disk embedding cache shared by every agent and run.

Layout, under ``$AGL_BENCH_HOME/embeddings`` (default ``~/.agl-bench/embeddings``)::

    <encoder_id>/                      # hash of the encoder's config and weights
        encoder.json                   # what the encoder is (for people)
        <manifest_sha256>/             # the manifest's content hash
            <split>-<which>.npy        # float16 (n_cells, dim) vectors, row-major per area
            <split>-<which>.json       # index: area ids, offsets, shape, dtype, keys
            ground-<h>x<w>.npy/.json   # ground photos of the manifest, by relative path
        texts/
            index.json + texts-<hash>.npy   # text vectors keyed by the sha256 of the text

Vectors are float16 and opened with ``np.load(mmap_mode="r")``, so many processes share one copy
in the page cache. Keys make stale vectors impossible: another encoder (other weights, config or
precision) has another ``encoder_id``, another manifest another ``sha256``; the index is checked
against both, and against the shape, dtype and area ids, on every read, and a file that does not
match is recomputed. Writes go to a temporary file and are renamed into place, under an exclusive
``flock`` on the folder, so two runs at once neither corrupt the cache nor encode twice.

Content is checked too, once per process and file (again whenever the file's size, inode or
modification time changes): the index holds the sha256 of its ``.npy`` file, and a file whose
bytes differ (flipped bytes, permuted rows) or that holds a non-finite value is recomputed, never
served; an encoder that returns a non-finite vector is refused. On a cache hit the manifest files
the vectors were computed from (area images, ground photos) are hashed against the manifest
before the vectors are used, so an image edited after the build cannot hide behind a warm cache.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agl_bench.core.errors import CacheError, ManifestError
from agl_bench.data.areas import AreaStore
from agl_bench.data.io import atomic_write_json, sha256_bytes, sha256_file
from agl_bench.data.manifest import Manifest

#: 2: the index holds the sha256 of its ``.npy`` file (version 1 files are recomputed).
CACHE_SCHEMA_VERSION = 2
DTYPE = np.float16

#: Files whose content was checked in this process, by ``(path, inode, size, mtime_ns)``: the
#: sha256 found (cache arrays: also checked finite).
_CHECKED: dict[tuple[str, int, int, int], str] = {}


def cache_root() -> Path:
    from agl_bench.data.datasets import data_home

    return data_home() / "embeddings"


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Exclusive advisory lock on ``folder`` (``flock`` on ``folder/.lock``; none without fcntl)."""
    folder.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(folder / ".lock", "a+b") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def _stat_key(path: Path) -> tuple[str, int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)


def _check_finite(array: np.ndarray, what: str) -> None:
    if not np.isfinite(array).all():
        bad = int(np.flatnonzero(~np.isfinite(np.asarray(array)).all(axis=-1))[0])
        raise CacheError(
            f"the encoder returned a non-finite vector (NaN or infinity) for {what}, item {bad}; "
            f"nothing was cached: check the encoder's weights and inputs"
        )


def _save_npy(path: Path, array: np.ndarray) -> str:
    """Write ``array`` as float16; returns the sha256 of the file written."""
    data = np.ascontiguousarray(array, dtype=DTYPE)
    _check_finite(data, path.name)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as handle:
            np.save(handle, data)
            handle.flush()
            os.fsync(handle.fileno())
        digest = sha256_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    key = _stat_key(path)
    if key is not None:
        _CHECKED[key] = digest
    return digest


def _load_npy(path: Path, rows: int, dim: int, sha256: Any = None) -> np.ndarray | None:
    """The memory-mapped array, or None when it is missing, not ``(rows, dim)`` float16, not
    the bytes of ``sha256`` (the index's record), or holds a non-finite value."""
    if not isinstance(sha256, str):
        return None
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError):
        return None
    if arr.dtype != DTYPE or arr.shape != (rows, dim):
        return None
    key = _stat_key(path)
    if key is None:
        return None
    if _CHECKED.get(key) != sha256:
        if sha256_file(path) != sha256 or not np.isfinite(arr).all():
            return None
        _CHECKED[key] = sha256
    return arr


def check_sources(manifest: Manifest, relpaths: Sequence[str]) -> None:
    """Hash the manifest files cached vectors were computed from, once per process and file.

    Raises:
        ManifestError: A file differs from the sha256 its manifest lists (the manifest's own
            hash, which keys the cache, cannot show that).
    """
    for relpath in dict.fromkeys(relpaths):
        path = manifest.file(relpath)
        expected = manifest.expected_sha256(relpath)
        key = _stat_key(path)
        if key is None:
            raise ManifestError(
                f"{path} is listed in manifest {manifest.id} but missing; rebuild the manifest"
            )
        if expected is None or _CHECKED.get(key) == expected:
            continue
        if sha256_file(path) != expected:
            raise ManifestError(
                f"{path} does not match the sha256 in its manifest: it changed after the build "
                f"(the embedding cache was not used); run `agl-bench verify {manifest.path}` "
                f"and rebuild"
            )
        _CHECKED[key] = expected


def _read_index(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


@dataclass(frozen=True)
class CellEmbeddings:
    """Cached vectors of every cell of one split.

    Attributes:
        vectors: ``(n_cells, dim)`` float16, memory-mapped; area ``a`` occupies rows
            ``offsets[a] .. offsets[a] + rows * cols`` in row-major cell order.
        area_ids: Areas in file order.
        offsets: ``(n_areas,)`` first row of each area.
        shapes: ``(n_areas, 2)`` cell grid ``(rows, cols)`` of each area.
    """

    vectors: np.ndarray
    area_ids: tuple[str, ...]
    offsets: np.ndarray
    shapes: np.ndarray
    _where: dict[str, int] = field(default_factory=dict, repr=False)

    def index_of(self, area_id: str) -> int:
        if not self._where:
            self._where.update({a: i for i, a in enumerate(self.area_ids)})
        try:
            return self._where[area_id]
        except KeyError:
            raise CacheError(f"area {area_id!r} is not in the cached split") from None

    def area(self, area_id: str) -> np.ndarray:
        """``(rows, cols, dim)`` float16 vectors of one area."""
        i = self.index_of(area_id)
        rows, cols = (int(v) for v in self.shapes[i])
        start = int(self.offsets[i])
        return self.vectors[start : start + rows * cols].reshape(rows, cols, -1)

    def lookup(self, area_index: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """``(n, dim)`` float32 vectors at cells ``(rows, cols)`` of areas ``area_index``."""
        area_index = np.asarray(area_index)
        flat = self.offsets[area_index] + np.asarray(rows) * self.shapes[area_index, 1] + cols
        return np.asarray(self.vectors[flat], dtype=np.float32)


class EmbeddingCache:
    """Embeddings of one encoder, computed once and read from disk afterwards.

    Args:
        encoder: Any :class:`~agl_bench.encoders.base.Encoder`.
        root: Cache folder (default: ``$AGL_BENCH_HOME/embeddings``).
        progress: Show a progress bar while encoding.

    Attributes:
        encoded: Items encoded by this object (0 on a run that found everything cached).
        reused: Items read from the cache instead of encoded, each counted once per object.
        hits, misses: Cache files found valid / (re)computed.
    """

    def __init__(self, encoder: Any, root: str | Path | None = None, progress: bool = False):
        self.encoder = encoder
        self.root = Path(root) if root is not None else cache_root()
        self.progress = progress
        self.folder = self.root / str(encoder.encoder_id)
        self.encoded = 0
        self.reused = 0
        self.hits = 0
        self.misses = 0
        self._counted: set[Any] = set()  # items already in `encoded` or `reused`

    def _tally(self, keys: Sequence[Any], encoded: bool = False, size: int = 1) -> None:
        """Count items (by key; ``size`` items per key) as read from the cache, or mark them as
        encoded here, so that nothing is counted twice."""
        new = [k for k in dict.fromkeys(keys) if k not in self._counted]
        self._counted.update(new)
        if not encoded:
            self.reused += size * len(new)

    # -- cells -----------------------------------------------------------------------------------
    def manifest_folder(self, manifest: Manifest) -> Path:
        return self.folder / manifest.sha256

    def cells(self, manifest: Manifest, split: str, which: str = "observe") -> CellEmbeddings:
        """Vectors of every cell of ``split`` (``which="goal"``: the cells goals are cut from)."""
        if which not in ("observe", "goal"):
            raise CacheError(f"which must be 'observe' or 'goal', got which={which!r}")
        areas = manifest.areas(split)
        if which == "goal" and all(a.goal_image is None for a in areas.values()):
            which = "observe"  # goals are cut from the observed cells
        folder = self.manifest_folder(manifest)
        stem = f"{split}-{which}"
        keys = {
            "schema_version": CACHE_SCHEMA_VERSION,
            "encoder_id": self.encoder.encoder_id,
            "manifest_sha256": manifest.sha256,
            "split": split,
            "which": which,
            "dim": int(self.encoder.dim),
            "dtype": np.dtype(DTYPE).name,
            "area_ids": list(areas),
            "shapes": [list(a.cells) for a in areas.values()],
        }
        found = self._read_cells(folder, stem, keys)
        items, rows = [(str(folder), stem)], sum(h * w for h, w in keys["shapes"])
        if found is not None:
            check_sources(manifest, _cell_sources(areas.values(), which))
            self.hits += 1
            self._tally(items, size=rows)
            return found
        with folder_lock(folder):
            found = self._read_cells(folder, stem, keys)  # another run may have written it
            if found is not None:
                check_sources(manifest, _cell_sources(areas.values(), which))
                self.hits += 1
                self._tally(items, size=rows)
                return found
            self.misses += 1
            self._tally(items, encoded=True)
            self._write_encoder_json()
            vectors = self._encode_cells(manifest, split, which)
            digest = _save_npy(folder / f"{stem}.npy", vectors)
            index = {**keys, "manifest_id": manifest.id, "rows": len(vectors), "sha256": digest}
            atomic_write_json(folder / f"{stem}.json", index)
        found = self._read_cells(folder, stem, keys)
        if found is None:
            raise CacheError(
                f"the cache file {folder / stem}.npy did not read back; check the disk"
            )
        return found

    def _read_cells(self, folder: Path, stem: str, keys: dict[str, Any]) -> CellEmbeddings | None:
        index = _read_index(folder / f"{stem}.json")
        if index is None or any(index.get(k) != v for k, v in keys.items()):
            return None
        shapes = np.asarray(keys["shapes"], dtype=np.int64).reshape(-1, 2)
        sizes = shapes[:, 0] * shapes[:, 1]
        rows = int(sizes.sum())
        if index.get("rows") != rows:
            return None
        vectors = _load_npy(folder / f"{stem}.npy", rows, keys["dim"], index.get("sha256"))
        if vectors is None:
            return None
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        return CellEmbeddings(vectors, tuple(keys["area_ids"]), offsets, shapes)

    def _encode_cells(self, manifest: Manifest, split: str, which: str) -> np.ndarray:
        store = AreaStore(manifest, cache_size=4)
        out = []
        ids = list(manifest.areas(split))
        bar = tqdm(ids, desc=f"embed {split} ({which})", unit="area", disable=not self.progress)
        for area_id in bar:
            cells = store.cells(area_id, which)
            flat = cells.reshape(-1, *cells.shape[2:])
            out.append(self.encoder.encode_aerial(flat).astype(DTYPE))
            self.encoded += len(flat)
        if not out:
            return np.zeros((0, self.encoder.dim), dtype=DTYPE)
        return np.concatenate(out)

    # -- content-keyed stores: texts and ground photos -------------------------------------------
    def texts(self, texts: Sequence[str]) -> np.ndarray:
        """``(n, dim)`` float32 vectors of ``texts``, keyed by the sha256 of each text."""
        keys = [sha256_bytes(t.encode("utf-8")) for t in texts]
        return self._keyed(
            self.folder / "texts",
            "texts",
            keys,
            lambda miss: self.encoder.encode([texts[i] for i in miss], "text"),
        )

    def ground(
        self, manifest: Manifest, relpaths: Sequence[str], size: tuple[int, int]
    ) -> np.ndarray:
        """``(n, dim)`` float32 vectors of a manifest's ground photos, resized to ``size``."""
        store = AreaStore(manifest, cache_size=2)

        def encode(miss: list[int]) -> np.ndarray:
            photos = np.stack([store.ground(relpaths[i], size) for i in miss])
            return np.asarray(self.encoder.encode(photos, "ground"))

        folder = self.manifest_folder(manifest)
        check_sources(manifest, relpaths)  # keyed by path: the bytes behind a path must match
        return self._keyed(folder, f"ground-{size[0]}x{size[1]}", list(relpaths), encode)

    def _keyed(self, folder: Path, stem: str, keys: list[str], encode: Any) -> np.ndarray:
        dim = int(self.encoder.dim)
        table, vectors = self._read_keyed(folder, stem, dim)
        if all(k in table for k in keys):
            self.hits += 1
            self._tally([(str(folder), stem, k) for k in keys])
            return self._gather(table, vectors, keys, dim)
        with folder_lock(folder):
            table, vectors = self._read_keyed(folder, stem, dim)
            missing = sorted(
                {i for i, k in enumerate(keys) if k not in table}, key=lambda i: keys[i]
            )
            unique: dict[str, int] = {}
            for i in missing:
                unique.setdefault(keys[i], i)
            self._tally([(str(folder), stem, k) for k in unique], encoded=True)
            self._tally([(str(folder), stem, k) for k in keys])
            if unique:
                self.misses += 1
                self._write_encoder_json()
                new = np.asarray(encode(list(unique.values())), dtype=DTYPE).reshape(-1, dim)
                self.encoded += len(new)
                old = np.asarray(vectors) if vectors is not None else np.zeros((0, dim), DTYPE)
                merged = np.concatenate([old, new])
                order = list(table) + list(unique)
                name = f"{stem}-{sha256_bytes(''.join(order).encode())[:16]}.npy"
                digest = _save_npy(folder / name, merged)
                previous = _read_index(folder / f"{stem}.json")
                atomic_write_json(
                    folder / f"{stem}.json",
                    {
                        "schema_version": CACHE_SCHEMA_VERSION,
                        "encoder_id": self.encoder.encoder_id,
                        "dim": dim,
                        "dtype": np.dtype(DTYPE).name,
                        "file": name,
                        "sha256": digest,
                        "keys": order,
                    },
                    indent=None,
                )
                if previous and previous.get("file") not in (None, name):
                    (folder / str(previous["file"])).unlink(missing_ok=True)
                table, vectors = self._read_keyed(folder, stem, dim)
        if vectors is None or not all(k in table for k in keys):
            raise CacheError(f"the cache in {folder} did not read back; check the disk")
        return self._gather(table, vectors, keys, dim)

    def _read_keyed(
        self, folder: Path, stem: str, dim: int
    ) -> tuple[dict[str, int], np.ndarray | None]:
        index = _read_index(folder / f"{stem}.json")
        if (
            index is None
            or index.get("schema_version") != CACHE_SCHEMA_VERSION
            or index.get("encoder_id") != self.encoder.encoder_id
            or index.get("dim") != dim
            or not isinstance(index.get("keys"), list)
        ):
            return {}, None
        keys = index["keys"]
        vectors = _load_npy(folder / str(index.get("file")), len(keys), dim, index.get("sha256"))
        if vectors is None:
            return {}, None
        return {k: i for i, k in enumerate(keys)}, vectors

    @staticmethod
    def _gather(table: dict[str, int], vectors: Any, keys: list[str], dim: int) -> np.ndarray:
        if not keys:
            return np.zeros((0, dim), dtype=np.float32)
        return np.asarray(vectors[[table[k] for k in keys]], dtype=np.float32)

    def _write_encoder_json(self) -> None:
        path = self.folder / "encoder.json"
        if not path.exists():
            cfg = {"encoder_id": self.encoder.encoder_id, "config": self.encoder.config()}
            atomic_write_json(path, cfg)


def _cell_sources(areas: Iterable[Any], which: str) -> list[str]:
    """Manifest files the ``which`` cells of ``areas`` are cut from."""
    out: list[str] = []
    for area in areas:
        if which == "goal" and area.goal_image is not None:
            out.append(area.goal_image)
        elif area.patches is not None:
            out.extend(area.patches)
        elif area.image is not None:
            out.append(area.image)
    return out


class SplitEmbeddings:
    """Everything an embedding-based agent looks up for one split: observed cells, goal cells,
    and the goals of every fixed episode, all from the cache.

    Args:
        cache: The embedding cache.
        manifest: The manifest.
        split: The split.
        modality: Goal modality (decides which goals are precomputed).
    """

    def __init__(self, cache: EmbeddingCache, manifest: Manifest, split: str, modality: str):
        self.cache, self.manifest, self.split, self.modality = cache, manifest, split, modality
        self.cells = cache.cells(manifest, split, "observe")
        self.goal_cells = cache.cells(manifest, split, "goal") if modality == "aerial" else None
        self.store = AreaStore(manifest, cache_size=2)
        self._text: dict[str, np.ndarray] = {}
        if modality == "text":
            if manifest.splits[split].episodes:  # the fixed episodes' goals, nothing more
                texts = [self._goal_text(e) for e in manifest.episodes(split)]
            else:  # no fixed episodes: any cell may be a goal
                texts = [t for a in manifest.areas(split).values() for t in (a.cell_text or ())]
            texts = list(dict.fromkeys(texts))
            self._text = dict(zip(texts, cache.texts(texts), strict=True))
        self._ground: dict[str, np.ndarray] = {}
        if modality == "ground" and manifest.splits[split].episodes:
            rel = sorted({e.ground for e in manifest.episodes(split) if e.ground is not None})
            first = next(iter(manifest.areas(split).values()))
            if rel:
                vecs = cache.ground(manifest, rel, tuple(first.cell_px))  # type: ignore[arg-type]
                self._ground = dict(zip(rel, vecs, strict=True))

    @property
    def dim(self) -> int:
        return int(self.cache.encoder.dim)

    def _goal_text(self, episode: Any) -> str:
        """The text goal of an episode: its own text, else its goal cell's description."""
        if episode.text is not None:
            return str(episode.text)
        gr, gc = episode.goal[0] + episode.window[0], episode.goal[1] + episode.window[1]
        return str(self.store.text(episode.area_id, gr, gc))

    def patch(self, area_id: str, row: int, col: int) -> np.ndarray:
        return np.asarray(self.cells.area(area_id)[row, col], dtype=np.float32)

    def goal(self, episode: Any) -> np.ndarray:
        """The goal vector of an :class:`~agl_bench.core.specs.Episode` in this modality."""
        gr, gc = episode.goal[0] + episode.window[0], episode.goal[1] + episode.window[1]
        if self.modality == "aerial":
            assert self.goal_cells is not None
            return np.asarray(self.goal_cells.area(episode.area_id)[gr, gc], dtype=np.float32)
        if self.modality == "text":
            text = self._goal_text(episode)
            if text not in self._text:
                self._text[text] = self.cache.texts([text])[0]
            return self._text[text]
        rel = str(episode.ground)
        if rel not in self._ground:
            size = tuple(self.store.area(episode.area_id).cell_px)
            self._ground[rel] = self.cache.ground(self.manifest, [rel], size)[0]  # type: ignore[arg-type]
        return self._ground[rel]
