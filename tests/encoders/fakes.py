"""A tiny numpy encoder (no torch) for cache and wrapper tests."""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agl_bench.encoders.base import Encoder, l2_normalise


class FakeEncoder(Encoder):
    """Quadrant mean colours through a seeded random projection; texts hashed to vectors.

    ``log`` (a folder) receives one file per encode call, so tests can count the work done
    across processes; ``delay`` slows each call to widen race windows.
    """

    name = "fake"

    def __init__(self, seed: int = 0, dim: int = 8, log: Path | None = None, delay: float = 0.0):
        self.seed, self._dim, self.log, self.delay = seed, dim, log, delay
        self.proj = np.random.default_rng(seed).normal(size=(12, dim))
        self.calls = 0

    @property
    def dim(self) -> int:
        return self._dim

    @property
    def encoder_id(self) -> str:
        return hashlib.sha256(f"fake-{self.seed}-{self._dim}".encode()).hexdigest()

    def config(self) -> dict[str, Any]:
        return {"encoder": self.name, "seed": self.seed, "dim": self._dim}

    def _note(self, n: int) -> None:
        self.calls += 1
        if self.log is not None:
            self.log.mkdir(parents=True, exist_ok=True)
            (self.log / f"{os.getpid()}-{time.perf_counter_ns()}").write_text(str(n))
        if self.delay:
            time.sleep(self.delay)

    def encode_aerial(self, patches: np.ndarray) -> np.ndarray:
        self._note(len(patches))
        n, h, w, _ = patches.shape
        q = patches.reshape(n, 2, h // 2, 2, w // 2, 3).mean(axis=(2, 4)).reshape(n, 12) / 255.0
        return l2_normalise(q @ self.proj)

    def encode_ground(self, photos: np.ndarray) -> np.ndarray:
        return self.encode_aerial(photos)

    def encode_text(self, texts: Sequence[str]) -> np.ndarray:
        self._note(len(texts))
        rows = []
        for t in texts:
            seed = int(hashlib.sha256(t.encode()).hexdigest()[:8], 16) + self.seed
            rows.append(np.random.default_rng(seed).normal(size=self._dim))
        return l2_normalise(np.array(rows).reshape(len(texts), self._dim))


def encode_calls(log: Path) -> int:
    return len(list(log.iterdir())) if log.exists() else 0


def goal_texts(manifest: Any, split: str) -> set[str]:
    """The texts a text-goal run of ``split`` encodes: its fixed episodes' goal descriptions."""
    from agl_bench.data.areas import AreaStore

    store = AreaStore(manifest)
    return {e.text or store.text(e.area_id, *e.goal) for e in manifest.episodes(split)}
