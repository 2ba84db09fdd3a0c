"""Observation features shared by the learned baselines (PPO, AiRLoc, Decision Transformer).

Every learned agent sees the same thing per step: the cached encoder vector of the patch under
it, the vector of the goal description, a sinusoidal feature of its position and the fraction of
the budget spent. Vectors come from the :class:`~agl_bench.data.cache.EmbeddingCache` (float16 on
disk), so training, the batched evaluator and the gym loop read the same inputs:

* batched evaluation: :meth:`Featuriser.batch` looks cells up in the cache of the split the
  episodes come from;
* the gym loop: :meth:`Featuriser.single` encodes the observed pixels with the encoder, in a
  block of rows as the cache does (texts come from the cache by content), and rounds them to
  float16 exactly as the cache stores them: the same numbers wherever the encoder's kernels
  round a row the same way in both (checked for the default encoder on the search track);
* training: :class:`~agl_bench.agents.training.EmbeddedWorld` holds a whole split's vectors.

Nothing here imports torch.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agl_bench.core.errors import AglError
from agl_bench.core.protocol import Grid

#: Rows of the block one gym-loop patch is encoded in (see :meth:`Featuriser._encode_one`): from
#: 16 rows on, the default encoder's CPU convolutions give a row the cache's numbers.
ENCODE_BLOCK = 16

#: Frequencies of the position feature; frequency 1 alone already tells every cell apart.
POSITION_FREQUENCIES = (1, 2)


def position_dim() -> int:
    return 4 * len(POSITION_FREQUENCIES)


def position_features(positions: np.ndarray, grid: Grid) -> np.ndarray:
    """``(n, 4 * len(POSITION_FREQUENCIES))`` sinusoidal features of ``(n, 2)`` positions.

    Row ``r`` maps to the angle ``pi * (r + 0.5) / rows`` (in ``(0, pi)``), times each frequency;
    ``(sin, cos)`` of an angle in ``(0, pi)`` is one-to-one, so every row (and every column) gets
    its own code: unlike the public GOMAA-Geo feature, column 0 and column ``cols - 1`` differ.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    parts = []
    for axis, size in ((0, grid.rows), (1, grid.cols)):
        base = math.pi * (pos[:, axis] + 0.5) / size
        for k in POSITION_FREQUENCIES:
            parts += [np.sin(k * base), np.cos(k * base)]
    return np.stack(parts, axis=1).astype(np.float32)


def feature_dim(embed_dim: int) -> int:
    """Length of one step's feature: patch, goal, position, budget fraction."""
    return 2 * embed_dim + position_dim() + 1


def assemble(
    patch: np.ndarray,
    goal: np.ndarray,
    positions: np.ndarray,
    steps: np.ndarray,
    grid: Grid,
    budget: int,
) -> np.ndarray:
    """``(n, feature_dim)`` float32 rows ``[patch | goal | position | step / budget]``."""
    n = len(patch)
    frac = (np.asarray(steps, dtype=np.float32).reshape(n, 1)) / float(budget)
    return np.concatenate(
        [
            np.asarray(patch, dtype=np.float32),
            np.asarray(goal, dtype=np.float32),
            position_features(positions, grid),
            frac,
        ],
        axis=1,
    )


def as_cached(vectors: np.ndarray) -> np.ndarray:
    """Round float32 vectors the way the cache stores them (float16), back to float32."""
    return np.asarray(vectors, dtype=np.float16).astype(np.float32)


class Featuriser:
    """Per-step features of a learned agent, in the batched evaluator and in the gym loop.

    Args:
        encoder: The encoder the agent was trained with.
        grid: The agent's grid.
        budget: The budget B the features are normalised by.
        modality: Goal modality of the run.
    """

    def __init__(self, encoder: Any, grid: Grid, budget: int, modality: str) -> None:
        from agl_bench.data.cache import EmbeddingCache

        self.encoder, self.grid, self.budget, self.modality = encoder, grid, budget, modality
        self.cache = EmbeddingCache(encoder)
        self._splits: dict[tuple[str, str], Any] = {}
        self._memo: dict[bytes | str, np.ndarray] = {}

    @property
    def dim(self) -> int:
        return feature_dim(int(self.encoder.dim))

    def split_embeddings(self, manifest: Any, area_id: str) -> Any:
        """The cached :class:`~agl_bench.data.cache.SplitEmbeddings` of the split holding
        ``area_id``."""
        from agl_bench.data.cache import SplitEmbeddings

        for split in manifest.splits:
            if area_id in manifest.areas(split):
                key = (manifest.sha256, split)
                if key not in self._splits:
                    self._splits[key] = SplitEmbeddings(self.cache, manifest, split, self.modality)
                return self._splits[key]
        raise AglError(f"area {area_id!r} is in no split of manifest {manifest.id}")

    def batch_goals(self, batch: Any) -> np.ndarray:
        """``(n, dim)`` goal vectors of a :class:`~agl_bench.agent_api.base.BatchView`."""
        return np.asarray(batch.goal_vectors(self.cache), dtype=np.float32)

    def batch_patches(self, batch: Any) -> np.ndarray:
        """``(n, dim)`` vectors of the cells a :class:`~agl_bench.agent_api.base.BatchView`'s agents
        stand on now."""
        return np.asarray(batch.patch_vectors(self.cache), dtype=np.float32)

    def batch(self, batch: Any, goals: np.ndarray) -> np.ndarray:
        """``(n, feature_dim)`` features of a batch now (``goals`` from :meth:`batch_goals`)."""
        patches = self.batch_patches(batch)
        return assemble(patches, goals, batch.positions, batch.steps, self.grid, self.budget)

    def _vector(self, item: Any, modality: str) -> np.ndarray:
        key: bytes | str = item if isinstance(item, str) else np.ascontiguousarray(item).tobytes()
        key = (modality + ":").encode() + key if isinstance(key, bytes) else modality + ":" + key
        if key not in self._memo:
            if modality == "text":
                vec = self.cache.texts([str(item)])[0]
            else:
                vec = as_cached(self._encode_one(np.asarray(item), modality))
            self._memo[key] = np.asarray(vec, dtype=np.float32)
        return self._memo[key]

    def _encode_one(self, pixels: np.ndarray, modality: str) -> np.ndarray:
        """One patch's vector, computed in a block of :data:`ENCODE_BLOCK` rows (the others
        zero), as the cache computes many at once. For a batch of one, CPU convolution kernels
        take another algorithm and round differently: the default encoder's vectors then
        differed from the cache's by one float16 step in about 0.2 % of their elements, enough
        to change an arg-max planner's path between the gym loop and the batched evaluator
        (measured on the search track: 85 of 500 belief episodes; none with the block)."""
        block = np.zeros((ENCODE_BLOCK, *pixels.shape), dtype=pixels.dtype)
        block[0] = pixels
        return np.asarray(self.encoder.encode(block, modality)[0])

    def single(self, observation: dict[str, Any]) -> np.ndarray:
        """``(1, feature_dim)`` features of one gym observation (pixels or text)."""
        patch = self._vector(observation["patch"], "aerial")
        goal = self._vector(observation["goal"], self.modality)
        pos = np.asarray(observation["position"]).reshape(1, 2)
        return assemble(
            patch[None], goal[None], pos, np.array([observation["step"]]), self.grid, self.budget
        )
