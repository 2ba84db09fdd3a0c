"""``agl-bench embed --backend ray``: the embedding cache filled by a Ray Data actor pool.

:class:`RayEmbeddingCache` is an :class:`~agl_bench.data.cache.EmbeddingCache` whose encoding steps
run
as Ray Data ``map_batches`` over a pool of actors, each holding one encoder (one GPU each when
the cluster has GPUs). Everything else (file names, index files, locks, float16 rounding, the
order of rows) is the cache's own code on the driver, so the files are the local ones, byte for
byte. Exactness comes from giving each worker the very units the local encoder computes on its
own: one area's cells per call (as the local cache encodes them), texts and ground photos in
slices of the encoder's batch size (as its forward passes slice them), and on CPU the same
number of torch threads as the driver (the vectors of a convolution depend on it in the last bit).

:meth:`RayEmbeddingCache.prefetch` encodes every unit a whole ``agl-bench embed`` will ask for
in one pass over one actor pool (each actor loads the model once); a unit it did not foresee is
encoded when the cache asks for it, by the same code.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.data.cache import DTYPE, EmbeddingCache
from agl_bench.data.io import sha256_bytes
from agl_bench.data.manifest import Manifest
from agl_bench.distributed.cluster import (
    DEFAULT_RETRIES,
    applied_env,
    cluster_cpus,
    cluster_gpus,
    connect,
    get,
    unwrap,
    worker_env,
)

#: Work units per Ray Data batch (each unit is still one encoder call).
UNITS_PER_BATCH = 4

Unit = dict[str, Any]


def unit_key(unit: Unit) -> str:
    """A unit's identity: what it encodes, not where it came from."""
    return sha256_bytes(json.dumps(unit, sort_keys=True).encode("utf-8"))


def torch_threads() -> int | None:
    """The driver's torch intra-op thread count (None without torch)."""
    try:
        import torch
    except ImportError:
        return None
    return int(torch.get_num_threads())


def set_torch_threads(threads: int | None) -> None:
    """Use the driver's thread count in a worker (Ray sets ``OMP_NUM_THREADS`` to its CPUs)."""
    if threads is None:
        return
    try:
        import torch
    except ImportError:
        return
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


class EncoderInfo:
    """What the driver's cache needs of an encoder built on a worker: id, dim and config."""

    def __init__(self, info: dict[str, Any]) -> None:
        self.name = str(info["name"])
        self.encoder_id = str(info["encoder_id"])
        self.dim = int(info["dim"])
        self.batch_size: int | None = info["batch_size"]
        self._config = info["config"]
        self._describe = str(info["describe"])

    def config(self) -> dict[str, Any]:
        return dict(self._config)

    def describe(self) -> str:
        return self._describe

    def encode(self, items: Any, modality: str) -> np.ndarray:
        raise AglError("the Ray embedding cache encodes on its workers, not on the driver")


def _make(options: dict[str, Any]) -> Any:
    from agl_bench.encoders.base import make_encoder

    set_torch_threads(options["threads"])
    return make_encoder(options["spec"], options["device"], options["half"], options["batch_size"])


def _describe(options: dict[str, Any], env: dict[str, str]) -> dict[str, Any]:
    with applied_env(env):
        enc = _make(options)
        batch = getattr(enc, "batch_size", None)
        return {
            "name": enc.name,
            "encoder_id": enc.encoder_id,
            "dim": int(enc.dim),
            "batch_size": int(batch) if isinstance(batch, int) else None,
            "config": enc.config(),
            "describe": enc.describe(),
        }


class UnitEncoder:
    """A Ray Data actor: one encoder; a batch of work units in, their float16 vectors out."""

    def __init__(self, options: dict[str, Any], env: dict[str, str]) -> None:
        self.env = env
        with applied_env(env):
            self.encoder = _make(options)
        self.stores: dict[str, Any] = {}

    def _store(self, unit: Unit) -> Any:
        from agl_bench.data.areas import AreaStore
        from agl_bench.distributed.cluster import load_checked_manifest

        path = unit["manifest_path"]
        if path not in self.stores:
            manifest = load_checked_manifest(path, unit["manifest_sha256"])
            self.stores[path] = AreaStore(manifest, cache_size=4)
        return self.stores[path]

    def encode(self, unit: Unit) -> np.ndarray:
        kind = unit["kind"]
        if kind == "cells":
            cells = self._store(unit).cells(unit["area"], unit["which"])
            flat = cells.reshape(-1, *cells.shape[2:])
            return np.asarray(self.encoder.encode_aerial(flat)).astype(DTYPE)
        if kind == "text":
            return np.asarray(self.encoder.encode(list(unit["texts"]), "text"), dtype=DTYPE)
        store = self._store(unit)
        size = tuple(unit["size"])
        photos = np.stack([store.ground(rel, size) for rel in unit["paths"]])
        return np.asarray(self.encoder.encode(photos, "ground"), dtype=DTYPE)

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out: list[bytes] = []
        rows: list[int] = []
        with applied_env(self.env):
            for text in batch["unit"].tolist():
                vectors = np.ascontiguousarray(self.encode(json.loads(text)), dtype=DTYPE)
                out.append(vectors.tobytes())
                rows.append(len(vectors))
        return {
            "key": batch["key"],
            "rows": np.array(rows, dtype=np.int64),
            "vectors": np.array(out, dtype=object),
        }


class RayEmbeddingCache(EmbeddingCache):
    """The embedding cache, encoding on a Ray cluster (see the module docs).

    Args:
        spec, device, half, batch_size: The encoder, as for
            :func:`~agl_bench.encoders.base.make_encoder`; ``device`` is used when the cluster
            has no GPUs (with GPUs every actor takes one and encodes on ``cuda``).
        root: Cache folder (default: ``$AGL_BENCH_HOME/embeddings``); the driver writes it.
        progress: Show Ray Data's progress bars.
        address: Ray cluster address (default: join the local cluster or start one).
        workers: Encoder actors (default and most: one per GPU, else one per CPU).
        retries: Re-runs of the task that describes the encoder when its worker died; the
            pool's actors are restarted, and their batches re-run, by Ray Data's defaults.
    """

    def __init__(
        self,
        spec: str | None = None,
        device: str | None = None,
        half: bool = False,
        batch_size: int = 256,
        root: str | Path | None = None,
        progress: bool = False,
        address: str | None = None,
        workers: int | None = None,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        self.ray = connect(address)
        gpus = cluster_gpus(self.ray)
        self.gpus_per_actor = 1 if gpus else 0
        slots = gpus or cluster_cpus(self.ray)  # actors hold theirs while they live
        self.n_workers = min(workers, slots) if workers is not None else slots
        if self.n_workers < 1:
            raise AglError(f"workers must be >= 1, got workers={workers}")
        self.options = {
            "spec": spec,
            "device": "cuda" if gpus else device,
            "half": half,
            "batch_size": batch_size,
            "threads": None if gpus else torch_threads(),
        }
        self.retries = retries
        self.env = worker_env()
        self.done: dict[str, np.ndarray] = {}
        self.passes = 0
        describe = self.ray.remote(num_gpus=self.gpus_per_actor, max_retries=retries)(_describe)
        info = get(self.ray, describe.remote(self.options, self.env))
        super().__init__(EncoderInfo(info), root, progress)

    # -- the actor pool --------------------------------------------------------------------------
    def encode_units(self, units: Sequence[Unit]) -> list[np.ndarray]:
        """float16 vectors of each unit, in order; one Ray Data pass for those not done yet."""
        import logging

        import ray.data

        keys = [unit_key(u) for u in units]
        todo = {k: u for k, u in zip(keys, units, strict=True) if k not in self.done}
        if todo:
            ctx = ray.data.DataContext.get_current()
            ctx.enable_progress_bars = bool(self.progress)
            ctx.print_on_execution_start = False
            logging.getLogger("ray.data").setLevel(logging.WARNING)
            items = [{"key": k, "unit": json.dumps(u, sort_keys=True)} for k, u in todo.items()]
            encoded = ray.data.from_items(items).map_batches(
                UnitEncoder,
                fn_constructor_kwargs={"options": self.options, "env": self.env},
                batch_size=UNITS_PER_BATCH,
                batch_format="numpy",
                compute=ray.data.ActorPoolStrategy(size=max(1, min(self.n_workers, len(todo)))),
                num_cpus=1,
                num_gpus=self.gpus_per_actor,
            )  # Ray Data restarts a dead actor and re-runs its batch (its defaults)
            try:
                rows = encoded.take_all()
            except AglError:
                raise
            except Exception as exc:  # Ray Data wraps what a worker raised
                raise unwrap(exc) from None
            self.passes += 1
            dim = int(self.encoder.dim)
            for row in rows:
                blob = bytes(row["vectors"])
                self.done[str(row["key"])] = np.frombuffer(blob, dtype=DTYPE).reshape(
                    int(row["rows"]), dim
                )
        missing = [k for k in keys if k not in self.done]
        if missing:
            raise AglError(f"the Ray encoders returned no vectors for {len(missing)} units; re-run")
        return [self.done[k] for k in keys]

    # -- units -----------------------------------------------------------------------------------
    @staticmethod
    def _where(manifest: Manifest) -> dict[str, str]:
        return {"manifest_path": str(manifest.path), "manifest_sha256": manifest.sha256}

    def _cell_units(self, manifest: Manifest, split: str, which: str) -> list[Unit]:
        where = self._where(manifest)
        return [
            {"kind": "cells", "area": a, "which": which, **where} for a in manifest.areas(split)
        ]

    def _chunks(self, items: Sequence[Any]) -> list[list[Any]]:
        """Slices of the encoder's batch size: the forward passes the local encoder makes."""
        size = self.encoder.batch_size or max(1, len(items))
        return [list(items[i : i + size]) for i in range(0, len(items), size)]

    def _text_units(self, texts: Sequence[str]) -> list[Unit]:
        return [{"kind": "text", "texts": chunk} for chunk in self._chunks(texts)]

    def _ground_units(
        self, manifest: Manifest, paths: Sequence[str], size: tuple[int, int]
    ) -> list[Unit]:
        where = self._where(manifest)
        return [
            {"kind": "ground", "paths": chunk, "size": list(size), **where}
            for chunk in self._chunks(paths)
        ]

    def _vectors(self, units: list[Unit]) -> np.ndarray:
        if not units:
            return np.zeros((0, self.encoder.dim), dtype=DTYPE)
        parts = self.encode_units(units)
        self.encoded += sum(len(p) for p in parts)
        return np.concatenate(parts)

    # -- what the cache calls ---------------------------------------------------------------------
    def _encode_cells(self, manifest: Manifest, split: str, which: str) -> np.ndarray:
        return self._vectors(self._cell_units(manifest, split, which))

    def texts(self, texts: Sequence[str]) -> np.ndarray:
        texts = list(texts)
        keys = [sha256_bytes(t.encode("utf-8")) for t in texts]

        def encode(miss: list[int]) -> np.ndarray:
            vectors = self._vectors(self._text_units([texts[i] for i in miss]))
            self.encoded -= len(vectors)  # the cache counts these itself
            return vectors

        return self._keyed(self.folder / "texts", "texts", keys, encode)

    def ground(
        self, manifest: Manifest, relpaths: Sequence[str], size: tuple[int, int]
    ) -> np.ndarray:
        rel = list(relpaths)

        def encode(miss: list[int]) -> np.ndarray:
            vectors = self._vectors(self._ground_units(manifest, [rel[i] for i in miss], size))
            self.encoded -= len(vectors)
            return vectors

        folder = self.manifest_folder(manifest)
        return self._keyed(folder, f"ground-{size[0]}x{size[1]}", rel, encode)

    # -- one pass for a whole embed ----------------------------------------------------------------
    def prefetch(self, manifest: Manifest, splits: Sequence[str], modalities: Sequence[str]) -> int:
        """Encode, in one pass, the units that ``SplitEmbeddings`` of ``splits`` x ``modalities``
        (in that order) will ask for and the cache lacks; returns how many units it encoded.

        A guess that misses only costs another pass later: the cache asks for what it needs.
        """
        units: list[Unit] = []
        for split in splits:
            areas = manifest.areas(split)
            which = ["observe"]
            if "aerial" in modalities and any(a.goal_image is not None for a in areas.values()):
                which.append("goal")
            for w in which:
                if not (self.manifest_folder(manifest) / f"{split}-{w}.json").is_file():
                    units += self._cell_units(manifest, split, w)
        if "text" in modalities:
            table, _ = self._read_keyed(self.folder / "texts", "texts", int(self.encoder.dim))
            known = set(table)
            for split in splits:
                texts = [t for a in manifest.areas(split).values() for t in (a.cell_text or ())]
                if manifest.splits[split].episodes:
                    texts += [e.text for e in manifest.episodes(split) if e.text is not None]
                missing: dict[str, str] = {}
                for t in texts:
                    k = sha256_bytes(t.encode("utf-8"))
                    if k not in known:
                        missing.setdefault(k, t)
                ordered = [missing[k] for k in sorted(missing)]  # the cache's order
                known.update(missing)
                units += self._text_units(ordered)
        if units:
            self.encode_units(units)
        return len(units)
